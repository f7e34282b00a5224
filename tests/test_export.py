"""`ps-jax export`: the whole inference as a jax.export artefact, runnable without
the model code, equal to `Model.predict` at its size."""
from __future__ import annotations

import json

import jax
import numpy as np
import pytest

import ps_jax
from ps_jax import cli
from ps_jax import export as ex

from conftest import TINY

H, W, ITERS = 66, 120, 3  # pads to 96x128: the artefact includes the padding


@pytest.fixture(scope="module")
def model(tiny_params):
    params, cfg = tiny_params
    return ps_jax.Model(params, cfg, name="tiny-fixture")


@pytest.fixture(scope="module")
def artefact(model, tmp_path_factory):
    out = tmp_path_factory.mktemp("export") / "tiny_66x120"
    ex.save_exported(out, model, H, W, batch=1, iters=ITERS)
    return out


def _pair():
    rng = np.random.default_rng(0)
    left = rng.uniform(0, 255, (H, W, 3)).astype(np.float32)
    return left, np.roll(left, -3, axis=1)


def test_written_whole(artefact):
    assert sorted(p.name for p in artefact.iterdir()) == sorted([ex.EXPORTED, ex.WEIGHTS, ex.META])
    assert not [p for p in artefact.parent.iterdir() if p.name.startswith(".")]  # no temp folder left
    meta = json.loads((artefact / ex.META).read_text())
    assert meta["input_shape"] == [1, H, W, 3] and meta["iters"] == ITERS and meta["platforms"] == ["cpu"]
    with pytest.raises(FileExistsError, match="not overwriting"):
        ex.save_exported(artefact, None, H, W)


def test_same_disparity_as_predict(model, artefact):
    left, right = _pair()
    want = model.predict(left, right, iters=ITERS)
    # plain jax: no ps_jax code involved in running it
    from safetensors.numpy import load_file
    exp = jax.export.deserialize(bytearray((artefact / ex.EXPORTED).read_bytes()))
    weights = load_file(str(artefact / ex.WEIGHTS))
    plain = np.asarray(exp.call(weights, left[None], right[None]))[0]
    assert plain.shape == (H, W)
    diff = np.abs(plain - want)
    assert diff.max() <= 1e-4, f"max |exported - predict| {diff.max():.2e} px"
    # the package loader: uint8 accepted and cast, [H,W,3] for batch 1
    loaded = ps_jax.load_exported(artefact)
    np.testing.assert_array_equal(loaded(left, right), plain)
    u8 = loaded(left.astype(np.uint8), right.astype(np.uint8))
    assert u8.shape == (H, W) and np.all(np.isfinite(u8))


def test_wrong_input_is_a_clear_error(artefact):
    loaded = ps_jax.load_exported(artefact)
    left, right = _pair()
    with pytest.raises(ValueError, match=r"left image has shape \(64, 128, 3\); this export takes \(1, 66, 120, 3\)"):
        loaded(np.zeros((64, 128, 3), np.float32), right)
    with pytest.raises(ValueError, match=r"right image has shape \(2, 66, 120, 3\)"):
        loaded(left, np.stack([right, right]))
    with pytest.raises(ValueError, match="dtype int64"):
        loaded(left.astype(np.int64), right)
    with pytest.raises(ValueError, match="NaN or inf"):
        loaded(np.full_like(left, np.nan), right)
    with pytest.raises(FileNotFoundError, match="not a ps-jax export"):
        ps_jax.load_exported(artefact.parent)


def test_cli_export(tmp_path, capsys):
    out = tmp_path / "cli_export"
    rc = cli.main(["export", "--checkpoint", str(TINY / "promptstereo_tiny.safetensors"), "--size", "64x128",
                   "--iters", "2", "--batch", "2", "--no-compilation-cache", str(out)])
    assert rc == 0, capsys.readouterr().err
    meta = json.loads((out / ex.META).read_text())
    assert meta["input_shape"] == [2, 64, 128, 3] and meta["iters"] == 2
    exp = jax.export.deserialize(bytearray((out / ex.EXPORTED).read_bytes()))
    assert [tuple(a.shape) for a in exp.in_avals[-2:]] == [(2, 64, 128, 3)] * 2
    assert tuple(exp.out_avals[0].shape) == (2, 64, 128)
    # a bad size and an existing output are one-line errors, exit code 2
    assert cli.main(["export", "--size", "64by128", str(tmp_path / "x")]) == 2
    assert "--size must be HxW" in capsys.readouterr().err
    assert cli.main(["export", "--size", "64x128", str(out)]) == 2
    assert "output exists" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_lowers_for_several_platforms(model):
    """One artefact for CPU and CUDA (lowering only: this test needs no GPU)."""
    exp = ex.export_model(model, 64, 128, batch=1, iters=1, platforms=("cpu", "cuda"))
    assert exp.platforms == ("cpu", "cuda")
    back = jax.export.deserialize(exp.serialize())
    assert back.platforms == ("cpu", "cuda") and tuple(back.out_avals[0].shape) == (1, 64, 128)
    with pytest.raises(ValueError, match="at least 64x64"):
        ex.export_model(model, 32, 128)


def test_input_scale_is_part_of_the_program(tiny_params, tmp_path):
    """A model that runs at 1.25x exports its resizes too: same disparity as its predict."""
    params, cfg = tiny_params
    scaled = ps_jax.Model(params, cfg, name="tiny-fixture", input_scale=1.25)
    out = ex.save_exported(tmp_path / "scaled", scaled, H, W, batch=1, iters=ITERS)
    assert json.loads((out / ex.META).read_text())["input_scale"] == 1.25
    left, right = _pair()
    want = scaled.predict(left, right, iters=ITERS)
    got = ps_jax.load_exported(out)(left, right)
    assert got.shape == (H, W)
    diff = np.abs(got - want)
    assert diff.max() <= 1e-4, f"max |exported - predict| {diff.max():.2e} px"
    # and it is not the unscaled program's answer
    plain = ps_jax.Model(params, cfg).predict(left, right, iters=ITERS)
    assert np.abs(got - plain).mean() > 1e-3
