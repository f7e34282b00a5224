"""Batch loader: determinism, exact resume, host sharding, worker processes."""

import numpy as np
import pytest

from train.data.augment import Augmentor
from train.data.loader import Loader
from train.data.synthetic import SyntheticStereo

SRC = SyntheticStereo(40, 72, max_disp=12, length=10, seed=5)
AUG = Augmentor(crop=(24, 48))


def take(loader, n):
    return [next(loader) for _ in range(n)]


def same(a, b):
    return a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)


def make(**kw):
    args = dict(source=SRC, transform=AUG, global_batch=4, seed=11, process_index=0, process_count=1)
    args.update(kw)
    return Loader(**args)


def test_batches_and_epochs():
    loader = make()
    batches = take(loader, 6)  # 10 samples, batch 4: 2 steps per epoch, 2 samples dropped
    b = batches[0]
    assert b["left"].shape == (4, 24, 48, 3) and b["disp"].shape == (4, 24, 48) and b["valid"].shape == (4, 24, 48)
    assert b["left"].dtype == np.float32 and b["valid"].dtype == np.float32
    for e in range(3):
        idx = np.concatenate([batches[2 * e]["index"], batches[2 * e + 1]["index"]])
        assert len(set(idx.tolist())) == 8  # no repeats within an epoch
    assert loader.state() == {"step": 6, "epoch": 3}
    assert not np.array_equal(batches[0]["index"], batches[2]["index"])  # reshuffled per epoch


def test_determinism_and_seed():
    a, b, c = take(make(), 3), take(make(), 3), take(make(seed=12), 3)
    assert all(same(x, y) for x, y in zip(a, b))
    assert not same(a[0], c[0])


def test_resume_gives_identical_next_batches():
    ref = take(make(), 7)
    first = make()
    take(first, 3)
    state = dict(first.state())  # e.g. stored in a checkpoint as JSON
    resumed = make(state=state)
    assert all(same(x, y) for x, y in zip(take(resumed, 4), ref[3:]))
    first.restore({"step": 1, "epoch": 0})
    assert same(next(first), ref[1])


def test_host_sharding_splits_global_batch():
    single = take(make(), 3)
    hosts = [take(make(process_index=h, process_count=2), 3) for h in range(2)]
    for t in range(3):
        h0, h1 = hosts[0][t], hosts[1][t]
        assert h0["left"].shape[0] == 2 and h1["left"].shape[0] == 2
        assert not set(h0["index"].tolist()) & set(h1["index"].tolist())
        # the two shares are exactly the global batch, sample for sample
        for k in single[t]:
            np.testing.assert_array_equal(np.concatenate([h0[k], h1[k]]), single[t][k])


@pytest.mark.slow  # worker processes
def test_worker_processes_match_in_process():
    ref = take(make(), 4)
    with make(workers=2) as loader:
        got = take(loader, 2)
        state = loader.state()
    got += take(make(state=state), 2)  # resume under another worker count (none)
    assert all(same(x, y) for x, y in zip(got, ref))
