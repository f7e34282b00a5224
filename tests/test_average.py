"""train.average: the weighted mean of two checkpoints of one lineage, and its refusals."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from safetensors import safe_open
from safetensors.numpy import load_file

from train.average import AverageError, average_params, main

ROOT = Path(__file__).resolve().parents[1]
FAR = ROOT / "train/init/ps_jax_tiny_wide_far.safetensors"
HOLES = ROOT / "train/init/ps_jax_tiny_wide_holes.safetensors"
REAL = ROOT / "train/init/ps_jax_tiny_real.safetensors"


def test_average_of_two_exports_is_their_weighted_mean(tmp_path):
    out = tmp_path / "avg.safetensors"
    assert main([str(FAR), str(HOLES), "--out", str(out), "--weights", "1", "3"]) == 0
    a, b, m = load_file(FAR), load_file(HOLES), load_file(out)
    assert m.keys() == a.keys()
    moved = 0
    for k in a:
        want = (0.25 * a[k].astype(np.float64) + 0.75 * b[k].astype(np.float64)).astype(np.float32)
        np.testing.assert_array_equal(m[k], want, err_msg=k)
        moved += not np.array_equal(a[k], b[k])
    assert moved > 100  # the two really differ, so the mean is not one of them
    # the export keeps the config, so load_model needs no preset
    with safe_open(str(out), "np") as f, safe_open(str(HOLES), "np") as g:
        assert f.metadata()["ps_jax_config"] == g.metadata()["ps_jax_config"]


def test_average_refuses_what_makes_no_average(tmp_path, capsys):
    # an output that is one of its inputs is refused before anything is read
    before = HOLES.read_bytes()
    assert main([str(FAR), str(HOLES), "--out", str(HOLES)]) == 2
    assert "is one of the inputs" in capsys.readouterr().err
    assert HOLES.read_bytes() == before
    # another config (tiny vs tiny-wide): one line naming the problem, nothing written
    out = tmp_path / "x.safetensors"
    assert main([str(REAL), str(HOLES), "--out", str(out)]) == 2
    assert "config" in capsys.readouterr().err and not out.exists()
    ones = {"a": {"w": np.ones((2, 3), np.float32)}}
    with pytest.raises(AverageError, match=r"tensor a/w: shape \(2, 3\) in the first, \(3, 2\)"):
        average_params([ones, {"a": {"w": np.ones((3, 2), np.float32)}}])
    with pytest.raises(AverageError, match="tensor a/b is only in checkpoint 2"):
        average_params([ones, {"a": {"w": np.ones((2, 3), np.float32), "b": np.zeros(1, np.float32)}}])
    for w in ([1.0], [-1.0, 2.0], [0.0, 0.0], [float("nan"), 1.0]):
        with pytest.raises(AverageError, match="weights"):
            average_params([ones, ones], w)
    mean = average_params([ones, {"a": {"w": np.zeros((2, 3), np.float32)}}], [3.0, 1.0])
    np.testing.assert_array_equal(mean["a"]["w"], np.full((2, 3), 0.75, np.float32))


def test_average_refuses_a_depth_anything_checkpoint(tiny_dir, tmp_path, capsys):
    out = tmp_path / "x.safetensors"
    assert main([str(tiny_dir / "depth_anything_v2_tiny.pth"), str(REAL), "--out", str(out)]) == 2
    assert "a Depth Anything V2 checkpoint" in capsys.readouterr().err and not out.exists()


def test_average_command_line_exit_status(tmp_path):
    r = subprocess.run([sys.executable, "-m", "train.average", str(FAR), "--out", str(tmp_path / "a.txt")],
                       cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and r.stderr.strip().startswith("train.average: --out"), r.stderr
