"""Training checkpoints: round trip, relative folders, keep-last-N."""

import jax.numpy as jnp
import numpy as np

from train.checkpoints import Checkpointer
from train.step import TrainState


def _state(v):
    params = {"a": {"kernel": jnp.full((3, 2), v, jnp.float32)}, "b": jnp.arange(4, dtype=jnp.float32) * v}
    opt = ({"mu": jnp.zeros(4) + v}, jnp.int32(7))
    return TrainState(jnp.int32(int(v)), params, opt, jnp.array([1, 2], jnp.uint32))


def test_round_trip_in_a_relative_folder(tmp_path, monkeypatch):
    # configs name relative folders ("runs/<name>/checkpoints"); orbax itself wants absolute ones
    monkeypatch.chdir(tmp_path)
    const = {"frozen": jnp.ones((2, 2))}
    ck = Checkpointer("runs/x/ck", keep=2, async_save=False)
    for step in (1, 2, 3):
        ck.save(step, _state(float(step)), const, {"loader": {"step": step}})
    ck.wait()
    assert ck.latest_step() == 3 and ck.all_steps() == [2, 3]  # the last 2 kept
    got, got_const, meta = ck.restore(_state(0.0), const)
    ck.close()
    want = _state(3.0)
    assert int(got.step) == 3 and meta["loader"] == {"step": 3}
    np.testing.assert_array_equal(got.params["a"]["kernel"], want.params["a"]["kernel"])
    np.testing.assert_array_equal(got.params["b"], want.params["b"])
    np.testing.assert_array_equal(got.opt_state[0]["mu"], want.opt_state[0]["mu"])
    assert int(got.opt_state[1]) == 7
    np.testing.assert_array_equal(got_const["frozen"], np.ones((2, 2)))
    assert (tmp_path / "runs" / "x" / "ck" / "3").is_dir()
