"""Training checkpoints: round trip, relative folders, keep-last-N, fallback from a
corrupt latest step, no non-finite state saved."""

import jax.numpy as jnp
import numpy as np
import pytest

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


def _two_steps(folder):
    ck = Checkpointer(folder, keep=3, async_save=False)
    for step in (1, 2):
        ck.save(step, _state(float(step)), {"frozen": jnp.ones((2, 2))}, {"loader": {"step": step}})
    ck.close()


def _truncate(step_dir):
    for f in (step_dir / "state").rglob("*"):
        if f.is_file() and f.parent.name == "d":
            with open(f, "r+b") as fh:
                fh.truncate(f.stat().st_size // 2)


CORRUPTIONS = {
    "truncated state file": _truncate,
    "missing _METADATA": lambda d: (d / "state" / "_METADATA").unlink(),
    "garbage metadata": lambda d: (d / "state" / "_METADATA").write_text("{not json"),
}


@pytest.mark.parametrize("kind", list(CORRUPTIONS))
def test_corrupt_latest_falls_back_to_the_previous_step(tmp_path, kind):
    _two_steps(tmp_path / "ck")
    CORRUPTIONS[kind](tmp_path / "ck" / "2")
    lines = []
    ck = Checkpointer(tmp_path / "ck", keep=3, async_save=False)
    got, const, meta, step = ck.restore_latest(_state(0.0), {"frozen": jnp.ones((2, 2))}, log=lines.append)
    assert step == 1 and int(got.step) == 1 and meta["loader"] == {"step": 1}
    np.testing.assert_array_equal(got.params["b"], np.arange(4, dtype=np.float32))
    assert len(lines) == 1 and "\n" not in lines[0]
    assert lines[0].startswith(f"checkpoint 2 in {tmp_path / 'ck'} is unreadable (")
    assert lines[0].endswith(f"moved to {tmp_path / 'ck' / '2.corrupt'}, resuming from step 1")
    # the corrupt step is out of the way: step 2 can be saved again, and is what resumes next
    assert ck.all_steps() == [1] and (tmp_path / "ck" / "2.corrupt").is_dir()
    ck.save(2, _state(5.0), const, {"loader": {"step": 2}})
    again = ck.restore_latest(_state(0.0), const, log=lines.append)
    ck.close()
    assert again[3] == 2 and float(again[0].params["b"][1]) == 5.0 and len(lines) == 1


def test_no_readable_checkpoint_is_an_error_and_moves_nothing(tmp_path):
    from train.checkpoints import NoReadableCheckpoint

    _two_steps(tmp_path / "ck")
    for step in ("1", "2"):
        _truncate(tmp_path / "ck" / step)
    ck = Checkpointer(tmp_path / "ck", keep=3, async_save=False)
    with pytest.raises(NoReadableCheckpoint, match="no readable checkpoint in .*step 2: .*; step 1: "):
        ck.restore_latest(_state(0.0), {"frozen": jnp.ones((2, 2))}, log=print)
    ck.close()
    assert sorted(p.name for p in (tmp_path / "ck").iterdir()) == ["1", "2"]
    assert Checkpointer(tmp_path / "empty").restore_latest(_state(0.0), {}) is None


def test_a_non_finite_state_is_never_saved(tmp_path):
    from train.checkpoints import NonFiniteState

    ck = Checkpointer(tmp_path / "ck", keep=3, async_save=False)
    ck.save(1, _state(1.0), {"frozen": jnp.ones((2, 2))}, {})
    bad = _state(1.0)
    bad.params["a"]["kernel"] = bad.params["a"]["kernel"].at[0, 1].set(jnp.nan)
    with pytest.raises(NonFiniteState, match=r"not saving step 2: non-finite values in 1 tensors \(params/a/kernel\)"):
        ck.save(2, bad, {"frozen": jnp.ones((2, 2))}, {})
    with pytest.raises(NonFiniteState, match=r"const/frozen"):
        ck.save(2, _state(1.0), {"frozen": jnp.full((2, 2), jnp.inf)}, {})
    ck.wait()
    assert ck.all_steps() == [1]
    ck.close()
    assert sorted(p.name for p in (tmp_path / "ck").iterdir()) == ["1"]


def test_leftover_temporary_folder_of_a_killed_save_is_removed(tmp_path):
    _two_steps(tmp_path / "ck")
    # what kill -9 during orbax's write leaves: a step folder under its temporary name
    (tmp_path / "ck" / "3.orbax-checkpoint-tmp-1797441677692498661" / "state").mkdir(parents=True)
    ck = Checkpointer(tmp_path / "ck", keep=3, async_save=False)
    assert ck.all_steps() == [1, 2]
    ck.save(3, _state(3.0), {"frozen": jnp.ones((2, 2))}, {})
    ck.close()
    assert sorted(p.name for p in (tmp_path / "ck").iterdir()) == ["1", "2", "3"]
