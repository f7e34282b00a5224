"""OneCycleLR equivalence: optax schedule vs torch.optim.lr_scheduler.OneCycleLR."""

import warnings

import numpy as np
import pytest

from train.schedule import one_cycle

torch = pytest.importorskip("torch")


def torch_lrs(max_lr, total, steps, pct=0.01):
    """torch learning rates at the given steps (scheduler stepped once per step)."""
    p = torch.nn.Parameter(torch.zeros(1))
    opt = torch.optim.AdamW([p], lr=max_lr)
    sched = torch.optim.lr_scheduler.OneCycleLR(
        opt, max_lr=max_lr, total_steps=total, pct_start=pct, anneal_strategy="linear",
        cycle_momentum=False, div_factor=25.0, final_div_factor=1e4)
    wanted, out = set(steps), {}
    for t in range(max(steps) + 1):
        if t in wanted:
            out[t] = opt.param_groups[0]["lr"]
        opt.step()
        sched.step()
    return np.array([out[t] for t in steps])


@pytest.mark.parametrize("total,pct", [(100, 0.05), (100, 0.3), (1000, 0.01), (200_000, 0.01)])
def test_matches_torch(total, pct):
    # (100, 0.01) is left out: torch itself divides by zero when pct*total == 1
    peak = int(round(pct * total)) - 1
    rng = np.random.default_rng(total)
    steps = sorted({0, 1, max(peak, 0), peak + 1, total // 2, total - 2, total - 1,
                    *rng.integers(0, total, 20).tolist()})
    if total == 200_000:
        # stepping torch 200k times takes long; the schedule is piecewise linear, so
        # check the large case on a subset that still covers both phases and the end
        steps = [s for s in steps if s < 5000] + [total - 1]
        ref = torch_lrs_sparse(2e-4, total, steps)
    else:
        ref = torch_lrs(2e-4, total, steps, pct)
    ours = np.array([float(one_cycle(2e-4, total, pct_start=pct)(s)) for s in steps])
    np.testing.assert_allclose(ours, ref, rtol=2e-6, atol=1e-12)


def torch_lrs_sparse(max_lr, total, steps):
    """torch rates at steps, jumping the scheduler's counter instead of stepping each time."""
    p = torch.nn.Parameter(torch.zeros(1))
    opt = torch.optim.AdamW([p], lr=max_lr)
    sched = torch.optim.lr_scheduler.OneCycleLR(
        opt, max_lr=max_lr, total_steps=total, pct_start=0.01, anneal_strategy="linear",
        cycle_momentum=False)
    out = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # get_lr outside step() warns; the value is what we want
        for t in steps:
            sched.last_epoch = t
            out.append(sched.get_lr()[0])
    return np.array(out)


def test_recipe_endpoints():
    f = one_cycle(2e-4, 200_000)
    np.testing.assert_allclose(float(f(0)), 8e-6, rtol=1e-6)
    np.testing.assert_allclose(float(f(1999)), 2e-4, rtol=1e-6)
    np.testing.assert_allclose(float(f(199_999)), 8e-10, rtol=1e-5)
    assert float(f(1000)) < float(f(1999)) and float(f(100_000)) < float(f(1999))
