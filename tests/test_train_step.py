"""The training step against the original's one-step fixture, loss decrease, 1 vs 8
devices, and SIGKILL / SIGTERM / resume of train/train.py.

Each distinct step program compiles for 1-2 minutes on a 2-core CPU, so the in-process
cases share one compiled step and the train.py runs share a persistent XLA cache."""
from __future__ import annotations

import json
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from flax import traverse_util

from ps_jax import torch_layout as ck

from conftest import ROOT, TINY, nhwc, rel_err, require_ref, subprocess_env

LR = 2e-4


def _fixture():
    from ps_jax import convert

    state = convert.read_state_dict(require_ref(TINY / "promptstereo_tiny.safetensors"))
    cfg = convert.infer_config(state)
    z = dict(np.load(require_ref(TINY / "case_train_64x128_b2.npz")))
    return convert.params_from_state_dict(state, cfg), cfg, state, z


def _batch(z):
    return {"left": nhwc(z["left"]), "right": nhwc(z["right"]),
            "disp": nhwc(z["gt_disp"])[..., 0], "valid": nhwc(z["valid"])[..., 0]}


def _adamw_first_step(p, g, sc):
    """torch's AdamW at step 1 on the clipped gradient g, in float64 numpy."""
    p, g = np.asarray(p, np.float64), np.asarray(g, np.float64)
    m, v = (1 - sc.b1) * g, (1 - sc.b2) * g * g
    return p * (1 - sc.lr * sc.weight_decay) - sc.lr / (1 - sc.b1) * m / (np.sqrt(v) / np.sqrt(1 - sc.b2) + sc.eps)


# Each step program compiles for 1-2 minutes on a 2-core CPU: every test but the
# declared-list check is in the slow tier.


@pytest.fixture(scope="module")
def golden():
    """The fixture's model and batch with one jitted step (lr fixed, 4 iterations)."""
    from train.step import StepConfig, init_state, make_step

    params, cfg, torch_state, z = _fixture()
    sc = StepConfig(lr=LR, constant_lr=True, iters=4, max_disp=64)
    state, const = init_state(params, cfg, sc)
    return SimpleNamespace(params=params, cfg=cfg, torch_state=torch_state, z=z, sc=sc, state=state, const=const,
                           step=jax.jit(make_step(cfg, sc)))


@pytest.mark.slow
def test_one_step_matches_original(golden):
    from train.step import make_optimizer, merge

    params, cfg, torch_state, z, sc = golden.params, golden.cfg, golden.torch_state, golden.z, golden.sc
    state, const = golden.state, golden.const
    # what gets no optimizer state: the frozen parts plus exactly the fixture's .grad-is-None tensors
    held = {k for k in ck.params_to_state_dict(const) if not k.startswith(("fnet.pretrained.", "fnet.mono_head."))}
    assert held == set(map(str, z["grad_no_grad_keys"]))
    assert set(ck.params_to_state_dict(state.params)) == {k[5:] for k in z if k.startswith("grad/")}

    new, m = golden.step(state, const, _batch(z))
    assert rel_err(m["loss"], z["loss"]) < 1e-4
    assert rel_err(m["terms"], z["loss_terms"]) < 1e-4
    for ours, ref in (("epe", "metric_EPE"), ("1px", "metric_1px"), ("3px", "metric_3px"), ("5px", "metric_5px")):
        assert rel_err(m[ours], z[ref]) < 1e-4, ours
    # float32 gradients differ from the fixture near a leaky-ReLU kink of the hourglass: 1e-3
    assert rel_err(m["grad_norm"], z["grad_total_norm"]) < 1e-3

    after = {k[len("after_step/"):]: v for k, v in z.items() if k.startswith("after_step/")}
    assert len(after) == 21
    # (1) the optimizer alone, fed the original's gradients: clip + AdamW equal torch's
    full_grad = {k: z.get("grad/" + k, np.zeros_like(v)) for k, v in torch_state.items()}
    grads, _ = _split_like(ck.state_dict_to_params(full_grad, params), state.params)
    opt = make_optimizer(sc)
    # jitted: run eagerly, optax's update compiles a kernel per op and leaf shape (about 1,000)
    apply = jax.jit(lambda p, g: optax.apply_updates(p, opt.update(g, opt.init(p), p)[0]))
    stepped = ck.params_to_state_dict(merge(apply(state.params, grads), const))
    for k, ref in after.items():
        assert rel_err(stepped[k], ref) < 1e-4, k
    # (2) the whole step with our own gradients. Adam's first moment after one step is
    # (1 - b1) * our clipped gradient, so that gradient is read back from the state ...
    mu = ck.params_to_state_dict(optax.tree_utils.tree_get(new.opt_state, "mu"))
    nu = ck.params_to_state_dict(optax.tree_utils.tree_get(new.opt_state, "nu"))
    g = {k: np.asarray(v, np.float64) / (1 - sc.b1) for k, v in mu.items()}
    for k in g:
        np.testing.assert_allclose(nu[k], (1 - sc.b2) * g[k] ** 2, rtol=1e-5, atol=1e-30, err_msg=k)
    # ... it is the original's clipped gradient (the well-determined heads exactly) ...
    ref_g = {k: z["grad/" + k] / (float(z["grad_total_norm"]) + 1e-6) for k in g}
    flat, ref = (np.concatenate([d[k].ravel() for k in sorted(g)]) for d in (g, ref_g))
    assert flat @ ref / (np.linalg.norm(flat) * np.linalg.norm(ref)) > 0.9999
    assert abs(np.linalg.norm(flat) - np.linalg.norm(ref)) < 1e-3 * np.linalg.norm(ref)
    raw = float(m["grad_norm"]) + 1e-6  # undo our clip: our raw gradient
    for k in ("classifier.weight", "spx.weight", "spx.bias", "update_block.mask.2.weight"):
        assert rel_err(g[k] * raw, z["grad/" + k]) < 1e-4, k
    # ... and every parameter moved exactly as an independent AdamW from that gradient says
    before = ck.params_to_state_dict(state.params)
    ours = ck.params_to_state_dict(merge(new.params, const))
    for k, gk in g.items():
        want = _adamw_first_step(before[k], gk, sc)
        tol = 1e-4 * LR + 2 * np.spacing(np.abs(want).astype(np.float32))
        bad = np.abs(ours[k] - want) > tol
        assert not bad.any(), f"{k}: {int(bad.sum())} elements off, worst {np.abs(ours[k] - want).max():.3g}"
    # against torch's step: the 3 untouched tensors stay bit-equal; elements that moved
    # differently (their gradients differ: sign flips of near-zero gradients on the far
    # side of the hourglass kink, or gradients small enough for eps to shape the step)
    # are rare
    for k, ref in after.items():
        if np.array_equal(ref, torch_state[k]):
            assert np.array_equal(ours[k], torch_state[k]), k
            continue
        off = np.abs(ours[k] - ref) > 1e-4 * np.abs(ref).max()
        assert np.mean(off) < 0.01, (k, float(np.mean(off)))
    assert sum(not np.array_equal(ref, torch_state[k]) for k, ref in after.items()) == 18


def test_non_finite_step_is_skipped_without_a_trace(golden):
    """One NaN pixel makes the loss and every gradient NaN: the step keeps params and
    optimizer state bit-equal and reports finite=0; the next good step then equals a
    good step taken from the original state."""
    batch = _batch(golden.z)
    bad = dict(batch, left=batch["left"].copy())
    bad["left"][1, 10, 20, 2] = np.nan
    before = jax.device_get(golden.state)
    skipped, m = golden.step(golden.state, golden.const, bad)
    assert not bool(m["finite"]) and not np.isfinite(float(m["loss"])) and not np.isfinite(float(m["grad_norm"]))
    same = lambda a, b: all(np.array_equal(x, y) for x, y in
                            zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True))
    assert same(skipped.params, before.params) and same(skipped.opt_state, before.opt_state)
    assert int(skipped.step) == int(before.step) + 1  # the data position and schedule move on
    after_skip, m1 = golden.step(skipped, golden.const, batch)
    direct, m2 = golden.step(golden.state, golden.const, batch)
    assert bool(m1["finite"]) and float(m1["loss"]) == float(m2["loss"])
    assert not same(after_skip.params, before.params)
    assert same(after_skip.params, direct.params) and same(after_skip.opt_state, direct.opt_state)


def _split_like(tree, like):
    from train.step import partition

    names = {"/".join(p) for p in traverse_util.flatten_dict(like)}
    return partition(tree, names)


def test_declared_gradless_match_the_original():
    """The declared gradless leaves are exactly the original's `.grad is None` tensors
    (conf behind the detached disparity, 14 unused), and conf trains once the
    disparity is not detached."""
    from ps_jax import get_config
    from train.step import ORIGINAL_FREEZE, gradless_paths

    z = np.load(require_ref(TINY / "case_train_64x128_b2.npz"))
    cfg = get_config("tiny")
    with_stop = gradless_paths(cfg, True, freeze=ORIGINAL_FREEZE)
    without = gradless_paths(cfg, False, freeze=ORIGINAL_FREEZE)
    assert {ck.path_to_torch_key(tuple(p.split("/"))) for p in with_stop} == set(map(str, z["grad_no_grad_keys"]))
    conf = {p for p in with_stop if p.startswith("conf_")}
    assert len(conf) == 3 and with_stop - conf == without
    # without freezing, the backbone and mono head stay held: the forward stops their gradient
    assert gradless_paths(cfg, True) >= with_stop | {p for p in gradless_paths(cfg, True) if p.startswith("fnet/pretrained/")}
    assert any(p.startswith("fnet/mono_head/") for p in gradless_paths(cfg, True))


@pytest.mark.slow  # compiles the training forward's gradient
def test_attached_backbone_gradless_are_the_zero_gradients():
    """With ``detach_backbone=False`` the loss reaches DINOv2 and the mono head: the
    leaves with an all-zero gradient are exactly the declared gradless ones
    (BACKBONE_UNUSED + UNUSED + DETACHED), and every ViT block and mono head conv
    gets a non-zero one."""
    from conftest import fast_jit
    from train.step import gradless_paths, loss_fn

    params, cfg, _, z = _fixture()
    cfg = cfg.replace(detach_backbone=False, unroll=True)
    grads = fast_jit(jax.grad(lambda p: loss_fn(p, cfg, _batch(z), 2, max_disp=64)[0]))(params)
    zero = {"/".join(k) for k, g in traverse_util.flatten_dict(grads).items() if not np.any(np.asarray(g))}
    assert zero == set(gradless_paths(cfg, True))
    assert not any(p.startswith(("fnet/pretrained/blocks", "fnet/mono_head/scratch/output_conv"))
                   for p in zero)
    vit = lambda paths: {p for p in paths if p.startswith("fnet/pretrained/")}
    assert vit(zero) == {"fnet/pretrained/mask_token"}
    assert len(vit(gradless_paths(cfg.replace(detach_backbone=True), True))) > 100


@pytest.mark.slow  # compiles the training forward's gradient
def test_mono_loss_reaches_only_the_backbone_and_adds_its_weighted_term():
    """``mono_loss``: the relative-depth term's gradient is non-zero on the mono head's
    depth output and on the ViT, zero on everything the mono depth does not depend on
    (stereo head, cost volume, refinement), and zero altogether when the backbone is
    detached (train.py refuses that combination). The step's loss is the original's
    plus the weighted term."""
    from conftest import fast_jit
    from ps_jax.loss import relative_depth_loss
    from ps_jax.model import forward
    from train.step import loss_fn
    from train.train import set_mono_bias

    params, cfg, _, z = _fixture()
    cfg = cfg.replace(detach_backbone=False, unroll=True)
    b = _batch(z)

    def mono_term(p, c):
        out = forward(p, c, b["left"], b["right"], 1, train=True)
        return relative_depth_loss(out["mono_depth"], b["disp"], b["valid"], 64)

    nonzero = lambda g: {"/".join(k) for k, v in traverse_util.flatten_dict(g).items() if np.any(np.asarray(v))}
    grad = fast_jit(jax.grad(lambda p: mono_term(p, cfg)))
    reached = nonzero(grad(params))
    assert "fnet/mono_head/scratch/output_conv2_2/kernel" in reached
    assert any(p.startswith("fnet/pretrained/blocks") for p in reached)
    assert all(p.startswith(("fnet/pretrained/", "fnet/mono_head/")) for p in reached), sorted(reached)[:5]
    assert nonzero(fast_jit(jax.grad(lambda p: mono_term(p, cfg.replace(detach_backbone=True))))(params)) == set()

    both = fast_jit(lambda p: (loss_fn(p, cfg, b, 2, max_disp=64), loss_fn(p, cfg, b, 2, max_disp=64, mono_loss=0.5)))
    (l0, m0), (l1, m1) = both(params)
    assert "mono" not in m0 and float(m1["mono"]) > 0
    np.testing.assert_allclose(float(l1), float(l0) + 0.5 * float(m1["mono"]), rtol=1e-6)
    assert 0 < float(m1["mono_live"]) <= 1

    # a dead final ReLU (what the tiny preset's random init gives): depth 0 everywhere, no
    # gradient, reported as mono_live 0; set_mono_bias revives it
    dead = set_mono_bias(params, -100.0)
    assert nonzero(grad(dead)) == set()
    assert float(both(dead)[1][1]["mono_live"]) == 0.0
    revived = set_mono_bias(dead, 1.0)
    assert "fnet/mono_head/scratch/output_conv2_2/kernel" in nonzero(grad(revived))
    assert float(both(revived)[1][1]["mono_live"]) > 0


def test_step_reports_the_mono_metrics_with_a_mono_loss():
    """make_step passes the mono term and its live share on to the log (the runner's
    dead-head check reads mono_live), and only when the loss has them. Traced, not run."""
    from train.step import StepConfig, init_state, make_step

    params, cfg, _, z = _fixture()
    cfg = cfg.replace(detach_backbone=False)
    b = _batch(z)
    for w, want in ((0.0, set()), (0.5, {"mono", "mono_live"})):
        sc = StepConfig(freeze=(), iters=1, mono_loss=w)
        state, const = init_state(params, cfg, sc)
        _, metrics = jax.eval_shape(make_step(cfg, sc), state, const, b)
        assert {"mono", "mono_live"} & set(metrics) == want
        assert {"loss", "epe", "finite", "grad_norm"} <= set(metrics)


def test_initial_optimizer_state_is_optax_own():
    """init_state makes AdamW's state on the host (zeros): bitwise what optax's init
    gives, leaf for leaf, for the default freeze and for none."""
    from ps_jax import get_config
    from ps_jax.model import init_params
    from train.step import StepConfig, init_state, make_optimizer, partition, trainable_paths

    cfg = get_config("tiny")
    params = init_params(cfg, 0)
    for sc in (StepConfig(), StepConfig(freeze=())):
        state, const = init_state(params, cfg, sc)
        train, _ = partition(params, trainable_paths(params, cfg, sc))
        want = make_optimizer(sc).init(train)
        got_leaves, got_def = jax.tree_util.tree_flatten(state.opt_state)
        want_leaves, want_def = jax.tree_util.tree_flatten(want)
        assert got_def == want_def
        assert all(a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b)
                   for a, b in zip(got_leaves, want_leaves))
        assert int(state.step) == 0 and state.step.dtype == np.int32


@pytest.mark.slow
def test_few_steps_reduce_loss(golden):
    from train.data.synthetic import SyntheticStereo

    # synthetic pairs at the fixture's batch shape, so the compiled step is reused
    ds = SyntheticStereo(64, 128, max_disp=16, seed=3)
    samples = [ds[i] for i in range(2)]
    batch = {k: np.stack([np.asarray(s[k], np.float32) for s in samples]) for k in ("left", "right", "disp", "valid")}
    state, losses = golden.state, []
    for _ in range(30):
        state, m = golden.step(state, golden.const, batch)
        losses.append(float(m["loss"]))
    first, last = np.mean(losses[:3]), np.mean(losses[-3:])
    print(f"loss over 30 steps: first3 {first:.3f} -> last3 {last:.3f}")
    assert np.all(np.isfinite(losses))
    assert last < 0.7 * first


_MULTI = textwrap.dedent("""
    import json, sys, time
    import jax, numpy as np, optax
    from ps_jax import get_config
    from ps_jax.model import init_params
    from train import parallel
    from train.data.synthetic import SyntheticStereo
    from train.step import StepConfig, init_state, make_step, merge
    assert jax.device_count() == 8, jax.devices()
    cfg = get_config("tiny")
    params = init_params(cfg, 0)
    ds = SyntheticStereo(64, 64, max_disp=16, seed=5)
    s = [ds[i] for i in range(8)]
    batch = {k: np.stack([np.asarray(x[k], np.float32) for x in s]) for k in ("left", "right", "disp", "valid")}
    sc = StepConfig(lr=1e-3, constant_lr=True, iters=2, freeze=())
    out = {}
    fsdp = int(sys.argv[1]) if len(sys.argv) > 1 else None
    for n in (1, 8):
        t = time.time()
        state, const = init_state(params, cfg, sc)
        mesh = parallel.make_mesh(n)
        fn, ssh, csh = parallel.compile_step(make_step(cfg, sc), mesh, state, const, fsdp if n > 1 else None)
        state, const = parallel.put(state, ssh), parallel.put(const, csh)
        state, m = fn(state, const, parallel.shard_batch(batch, mesh))
        out[n] = (float(m["loss"]), jax.device_get(state.params),
                  jax.device_get(optax.tree_utils.tree_get(state.opt_state, "mu")))
        print(n, "devices:", round(time.time() - t, 1), "s", file=sys.stderr, flush=True)
    l1, l8 = out[1][0], out[8][0]
    p0 = jax.tree_util.tree_leaves(init_state(params, cfg, sc)[0].params)
    a = jax.tree_util.tree_leaves(out[1][1]); b = jax.tree_util.tree_leaves(out[8][1])
    # each run's clipped gradient, read back from Adam's first moment (1 - b1) * g
    g1, g8 = ([np.asarray(x, np.float64) / (1 - sc.b1) for x in jax.tree_util.tree_leaves(out[n][2])] for n in (1, 8))
    gmax = max(float(np.abs(x).max()) for x in g1)
    grad_diff = max(float(np.abs(x - y).max()) for x, y in zip(g1, g8)) / gmax
    # an independent AdamW first step from each run's own gradient gives its parameters
    def adamw(p, g):
        p = np.asarray(p, np.float64)
        return p * (1 - sc.lr * sc.weight_decay) - sc.lr * g / (np.abs(g) + sc.eps)
    adam_off = 0
    for n, gs in ((1, g1), (8, g8)):
        for p, g, q in zip(p0, gs, jax.tree_util.tree_leaves(out[n][1])):
            adam_off += int(np.sum(np.abs(q - adamw(p, g)) > 1e-4 * sc.lr + 2 * np.spacing(np.abs(q))))
    # elements where the two runs moved differently: their gradients differ in sign, or
    # are so small that eps shapes the step (lr * g / (|g| + eps))
    off = [np.abs(x - y) > 0.01 * sc.lr for x, y in zip(a, b)]
    flips = sum(int(o.sum()) for o in off)
    unexplained = sum(int(np.sum(o & (np.sign(x) == np.sign(y)) & (np.minimum(np.abs(x), np.abs(y)) >= 1e3 * sc.eps)))
                      for x, y, o in zip(g1, g8, off))
    n = sum(x.size for x in a)
    print(json.dumps({"loss1": l1, "loss8": l8, "grad_diff_rel": grad_diff, "adamw_elements_off": adam_off,
                      "elements_off_by_1pct_lr": flips, "off_with_same_sign": unexplained, "elements": n}))
""")


@pytest.mark.slow
@pytest.mark.heavy  # a subprocess compiling the step on 8 fake devices
def test_one_vs_eight_devices():
    env = subprocess_env(XLA_FLAGS="--xla_force_host_platform_device_count=8")
    r = subprocess.run([sys.executable, "-c", _MULTI], env=env, cwd=ROOT, capture_output=True, text=True, timeout=1800)
    assert r.returncode == 0, r.stderr[-3000:]
    res = json.loads(r.stdout.strip().splitlines()[-1])
    print("1 vs 8 devices:", res)
    assert abs(res["loss1"] - res["loss8"]) <= 1e-5 * abs(res["loss1"])
    # measured: equal losses; gradients equal to 1.4e-3 of their largest element (near-kink
    # elements under another reduction order); 0.13 % of the elements move differently,
    # each one a gradient whose sign the other order flips or one small enough for eps
    assert res["grad_diff_rel"] < 5e-3
    assert res["adamw_elements_off"] == 0
    assert res["off_with_same_sign"] == 0
    assert res["elements_off_by_1pct_lr"] <= 5e-3 * res["elements"]


def _train_cmd(run_dir, steps):
    # relative folders, as the configs give them (run from the test's tmp folder)
    run_dir = run_dir.name
    return [sys.executable, str(ROOT / "train" / "train.py"), "--config", "tiny-synthetic",
            f"--total_steps={steps}", "--crop", "64", "128", "--synth_size", "80", "160", "--synth_max_disp=20",
            "--synth_photos=none", "--batch=2", "--train_iters=2", "--workers=0", "--ckpt_every=4", "--keep=2",
            "--val_synthetic=0", f"--ckpt_dir={run_dir}/ck", f"--log_dir={run_dir}", "--export=none",
            "--tensorboard=false"]


def _rows(run_dir):
    path = Path(run_dir) / "metrics.jsonl"
    if not path.exists():
        return []
    rows = []
    for line in path.read_text().splitlines():
        try:
            rows.append(json.loads(line))
        except ValueError:  # a line being written
            break
    return [r for r in rows if "loss" in r]


def _wait(p, ready, what, timeout=600):
    deadline = time.time() + timeout
    while time.time() < deadline and p.poll() is None and not ready():
        time.sleep(0.02)
    assert p.poll() is None, f"training ended before {what}"
    assert ready(), f"timed out waiting for {what}"


@pytest.mark.slow
def test_sigkill_sigterm_and_resume(tmp_path):
    # every run is the same program: the first compiles, the others load it from this cache
    env = subprocess_env(True, JAX_COMPILATION_CACHE_DIR=str(tmp_path / "xla_cache"),
                         JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0", JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES="-1")
    steps = 12
    ref = tmp_path / "ref"
    r = subprocess.run(_train_cmd(ref, steps), env=env, cwd=tmp_path, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-3000:]
    want = {x["step"]: x["loss"] for x in _rows(ref)}
    assert sorted(want) == list(range(1, steps + 1))

    run = tmp_path / "run"
    # 1) SIGKILL once checkpoint 4 is in place (orbax renames it there when complete) and step 5 is logged
    p = subprocess.Popen(_train_cmd(run, steps), env=env, cwd=tmp_path, stdout=subprocess.DEVNULL,
                         stderr=subprocess.DEVNULL)
    _wait(p, lambda: (run / "ck" / "4").is_dir() and any(x["step"] == 5 for x in _rows(run)), "checkpoint 4")
    p.send_signal(signal.SIGKILL)
    p.wait()
    killed = len(_rows(run))
    assert max(x["step"] for x in _rows(run)) < steps

    # 2) resume, then SIGTERM after its first step: it must save where it is and exit 75 (requeue)
    p = subprocess.Popen(_train_cmd(run, steps), env=env, cwd=tmp_path, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    _wait(p, lambda: len(_rows(run)) > killed, "the resumed run's first step")
    p.send_signal(signal.SIGTERM)
    out, err = p.communicate(timeout=300)
    assert p.returncode == 75, err[-3000:]
    first = int(next(l for l in out.splitlines() if l.startswith("resumed")).split()[-1])
    assert first >= 4
    termed = _rows(run)[killed:]
    at = termed[-1]["step"]
    assert f"signal {int(signal.SIGTERM)}: saved step {at}, exiting" in out, out[-2000:]
    assert at < steps and (run / "ck" / str(at)).is_dir()

    # 3) resume from the SIGTERM checkpoint and finish
    r = subprocess.run(_train_cmd(run, steps), env=env, cwd=tmp_path, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-3000:]
    assert f"at step {at}" in next(l for l in r.stdout.splitlines() if l.startswith("resumed"))
    rows = termed + _rows(run)[killed + len(termed):]
    print(f"killed after step {killed}, resumed at {first}, SIGTERM saved {at}:",
          [(x["step"], x["loss"], want[x["step"]]) for x in rows])
    assert [x["step"] for x in rows] == list(range(first + 1, steps + 1))
    for x in rows:
        assert x["loss"] == want[x["step"]]  # bitwise: same program, same state, same batches


@pytest.mark.slow  # compiles the tiny model's inference at 64x128
def test_validate_scores_like_evaluate(tiny_params, tmp_path):
    """train.validate goes through ps_jax.evaluate: the same numbers as predicting and
    scoring each held-out pair by hand under the protocol (mask gt < 192, Bad-2)."""
    import dataclasses

    from ps_jax.api import Model
    from ps_jax.metrics import image_metrics
    from train.data.synthetic import SyntheticStereo
    from train.train import load_config, validate

    params, cfg = tiny_params
    tc = dataclasses.replace(load_config("tiny-synthetic"), crop=(64, 128), val_synthetic=2, val_iters=2,
                             synth_photos=None, val_sets=[("KITTI2015", str(tmp_path / "absent"))])
    out = validate(tc, params, cfg)
    assert sorted(out) == ["val/mean_epe", "val/synthetic/bad2", "val/synthetic/epe"]  # absent roots are left out
    ds = SyntheticStereo(64, 128, max_disp=tc.synth_max_disp, length=2, seed=tc.seed + 1, photos=None)
    model = Model(params, cfg, name="val")
    rs = [image_metrics(model.predict(s.left, s.right, 2), s.disp, s.valid, 2.0, 192) for s in ds.samples()]
    assert out["val/synthetic/epe"] == pytest.approx(np.mean([r.epe for r in rs]), rel=1e-6)
    assert out["val/synthetic/bad2"] == pytest.approx(np.mean([r.bad for r in rs]), rel=1e-6)
    assert out["val/mean_epe"] == out["val/synthetic/epe"]
    # at val_input_scale the held-out pairs run as the scaled model's predict runs them
    scaled = validate(dataclasses.replace(tc, val_input_scale=1.25), params, cfg)
    model = Model(params, cfg, name="val", input_scale=1.25)
    rs = [image_metrics(model.predict(s.left, s.right, 2), s.disp, s.valid, 2.0, 192) for s in ds.samples()]
    assert scaled["val/synthetic/epe"] == pytest.approx(np.mean([r.epe for r in rs]), rel=1e-6)
    assert scaled["val/synthetic/epe"] != out["val/synthetic/epe"]
