"""Failure behaviour of `ps-jax infer` / `ps-jax eval`, through a subprocess.

Each test runs the real command line (tests/standin_cli.py swaps in a constant
stand-in model and logs every load / predict call) and checks the exit code, the
message and the files left on disk.
"""
import hashlib
import json
import os
import struct
import subprocess
import sys
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest

from ps_jax import fileio

ROOT = Path(__file__).resolve().parents[1]
STANDIN = ROOT / "tests" / "standin_cli.py"


def run_cli(tmp_path, *argv, spec=None, real=False):
    """-> (returncode, stdout, stderr, log of model calls)."""
    log = tmp_path / "model_calls.log"
    log.unlink(missing_ok=True)
    env = dict(os.environ, PYTHONPATH=str(ROOT), PS_JAX_STANDIN=json.dumps(spec or {}),
               PS_JAX_STANDIN_LOG=str(log))
    cmd = [sys.executable, "-m", "ps_jax.cli"] if real else [sys.executable, str(STANDIN)]
    p = subprocess.run(cmd + [str(a) for a in argv], cwd=ROOT, env=env, capture_output=True, text=True,
                       timeout=300)
    calls = [json.loads(x) for x in log.read_text().splitlines()] if log.exists() else []
    return p.returncode, p.stdout, p.stderr, calls


def img(path, h=20, w=30, seed=0, red=None):
    path.parent.mkdir(parents=True, exist_ok=True)
    rgb = np.random.default_rng(seed).integers(2, 256, (h, w, 3), dtype=np.uint8)
    if red is not None:
        rgb[0, 0, 0] = red
    cv2.imwrite(str(path), rgb[..., ::-1])
    return path


def digest(path):
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def tree(root):
    return sorted(p.relative_to(root).as_posix() for p in Path(root).rglob("*") if p.is_file())


def one_error_line(err, *fragments):
    lines = [x for x in err.splitlines() if x.startswith("ps-jax: error: ")]
    assert len(lines) == 1, err
    for f in fragments:
        assert str(f) in lines[0], lines[0]
    return lines[0]


# ---------------------------------------------------------------- outputs never replace inputs


def test_out_equal_to_input_folder_never_overwrites(tmp_path):
    L, R = tmp_path / "L", tmp_path / "R"
    for d, seed in ((L, 0), (R, 1)):
        img(d / "a.png", seed=seed)
        img(d / "a_color.png", seed=seed + 5)  # the user's own file, also an input pair
    before = {p: digest(p) for p in L.iterdir()}
    rc, _, err, calls = run_cli(tmp_path, "infer", L, R, "--out", L)
    assert rc == 2
    one_error_line(err, f"output {L / 'a_color.png'} would overwrite the input {L / 'a_color.png'}")
    assert {p: digest(p) for p in L.iterdir()} == before  # nothing written, nothing replaced
    assert calls == []  # refused before the model was loaded


def test_out_in_an_input_folder_or_matching_an_input_glob(tmp_path):
    img(tmp_path / "d" / "l.png")
    img(tmp_path / "d" / "r.png", seed=1)
    # the outputs (l.pfm, l_disp16.png, l_color.png) would sit beside the inputs
    rc, _, err, calls = run_cli(tmp_path, "infer", tmp_path / "d" / "l.png", tmp_path / "d" / "r.png",
                                "--out", tmp_path / "d")
    assert rc == 2 and calls == []
    one_error_line(err, f"output folder {tmp_path / 'd'} holds input files")
    # through a symbolic link to the same folder
    (tmp_path / "link").symlink_to(tmp_path / "d")
    rc, _, err, _ = run_cli(tmp_path, "infer", tmp_path / "d" / "l.png", tmp_path / "d" / "r.png",
                            "--out", tmp_path / "link")
    assert rc == 2 and "holds input files" in err
    # an output folder that a glob reads: g/left_out/a_color.png matches g/left*/*.png
    img(tmp_path / "g" / "left" / "a.png")
    img(tmp_path / "g" / "right" / "a.png", seed=1)
    rc, _, err, calls = run_cli(tmp_path, "infer", str(tmp_path / "g" / "left*" / "*.png"),
                                str(tmp_path / "g" / "right*" / "*.png"), "--out", tmp_path / "g" / "left_out",
                                "--format", "none", "--color", "jet")
    assert rc == 2 and calls == []
    one_error_line(err, "matches the input pattern")
    assert sorted(tree(tmp_path / "d")) == ["l.png", "r.png"] and not (tmp_path / "g" / "left_out").exists()


def test_unwritable_out_is_found_before_inference(tmp_path):
    img(tmp_path / "l.png")
    img(tmp_path / "r.png", seed=1)
    (tmp_path / "file").write_text("x")
    rc, _, err, calls = run_cli(tmp_path, "infer", tmp_path / "l.png", tmp_path / "r.png",
                                "--out", tmp_path / "file" / "sub")
    assert rc == 2 and calls == []
    one_error_line(err, "lies below a file", tmp_path / "file")
    if os.geteuid() != 0:
        ro = tmp_path / "ro"
        ro.mkdir(mode=0o500)
        rc, _, err, calls = run_cli(tmp_path, "infer", tmp_path / "l.png", tmp_path / "r.png", "--out", ro / "o")
        assert rc == 2 and calls == [] and "cannot be written" in err
    elif Path("/sys").is_dir():
        # even root cannot create folders in sysfs
        rc, _, err, calls = run_cli(tmp_path, "infer", tmp_path / "l.png", tmp_path / "r.png",
                                    "--out", "/sys/ps_jax_test_out")
        assert rc == 2 and calls == []
        one_error_line(err, "output folder cannot be written", "/sys/ps_jax_test_out")
    # the probe leaves nothing behind
    rc, _, err, _ = run_cli(tmp_path, "infer", tmp_path / "l.png", tmp_path / "r.png", "--out",
                            tmp_path / "new" / "deep", "--format", "pfm", "--color", "none")
    assert rc == 0, err
    assert tree(tmp_path / "new") == ["deep/l.pfm"]


# ---------------------------------------------------------------- validate first, --skip-bad


def test_bad_ground_truth_stops_before_the_model_or_is_skipped(tmp_path):
    for s, seed in (("A", 0), ("B", 1), ("C", 2)):
        img(tmp_path / "in" / s / "im0.png", seed=seed)
        img(tmp_path / "in" / s / "im1.png", seed=seed)
        fileio.write_pfm(tmp_path / "gt" / f"{s}.pfm", np.full((20, 30), 4.0, np.float32))
    (tmp_path / "gt" / "B.pfm").write_bytes(b"Pf\n30 20\n-1.0\n" + b"\0" * 10)  # truncated
    out = tmp_path / "out"
    argv = ["infer", tmp_path / "in", "--gt", tmp_path / "gt", "--out", out, "--format", "pfm", "--color", "none"]
    rc, _, err, calls = run_cli(tmp_path, *argv)
    assert rc == 2 and calls == [] and not out.exists()
    one_error_line(err, "cannot decode PFM", tmp_path / "gt" / "B.pfm")
    rc, stdout, err, calls = run_cli(tmp_path, *argv, "--skip-bad")
    assert rc == 3
    assert f"ps-jax: skipped B: cannot decode PFM" in err and str(tmp_path / "gt" / "B.pfm") in err
    assert "1 skipped, 0 with a non-finite prediction (exit code 3)" in err
    assert tree(out) == ["A.pfm", "A_error.png", "C.pfm", "C_error.png"]
    assert "wrote 4 files for 2 of 3 pair(s)" in stdout
    assert [c[0] for c in calls].count("predict") == 3  # A (and its timed rerun: first of its shape), C


def _kitti(root, n=3, bad=None):
    base = root / "2015" / "training"
    for i in range(n):
        fid = f"{i:06d}_10.png"
        img(base / "image_2" / fid, seed=i)
        img(base / "image_3" / fid, seed=i + 9)
        gt = np.full((20, 30), 4 * 256, np.uint16)
        (base / "disp_occ_0").mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(base / "disp_occ_0" / fid), gt)
    if bad == "truncated":
        p = base / "disp_occ_0" / "000001_10.png"
        p.write_bytes(p.read_bytes()[:40])
    elif bad == "8bit":
        cv2.imwrite(str(base / "disp_occ_0" / "000001_10.png"), np.full((20, 30), 4, np.uint8))
    return base / "disp_occ_0" / "000001_10.png"


@pytest.mark.parametrize("bad, message", [("truncated", "cannot decode image"),
                                          ("8bit", "an 8-bit PNG is not a disparity map")])
def test_eval_bad_gt_stops_or_skip_bad_writes_summary(tmp_path, bad, message):
    bad_file = _kitti(tmp_path / "kitti", bad=bad)
    out = tmp_path / "res"
    argv = ["eval", "--dataset", "KITTI2015", "--root", tmp_path / "kitti", "--out", out, "--iters", 1,
            "--no-retime", "--save-pred"]
    rc, _, err, calls = run_cli(tmp_path, *argv)
    assert rc == 2 and calls == [] and not out.exists()
    one_error_line(err, message, bad_file)
    rc, stdout, err, calls = run_cli(tmp_path, *argv, "--skip-bad")
    assert rc == 3, err
    assert f"ps-jax: skipped KITTI2015/000001: {message}" in err
    summary = json.loads((out / "summary.json").read_text())
    r = summary["datasets"]["KITTI2015"]
    assert summary["complete"] is False and r["scored_images"] == 2 and r["images"] == 3
    assert [x["name"] for x in r["skipped"]] == ["KITTI2015/000001"] and str(bad_file) in r["skipped"][0]["problem"]
    assert r["epe"] == pytest.approx(1.0)  # const 5 vs GT 4
    rows = (out / "per_image.csv").read_text().splitlines()
    assert [x.split(",")[1] for x in rows[1:]] == ["000000", "000002"]
    assert tree(out / "KITTI2015") == ["pred/000000.pfm", "pred/000002.pfm"]


# ---------------------------------------------------------------- non-finite predictions


def test_nonfinite_prediction_is_reported_and_not_written(tmp_path):
    for s, red in (("A", 10), ("B", 0), ("C", 20)):
        img(tmp_path / "in" / s / "im0.png", red=red)
        img(tmp_path / "in" / s / "im1.png", seed=1)
    out = tmp_path / "out"
    rc, stdout, err, _ = run_cli(tmp_path, "infer", tmp_path / "in", "--out", out, spec={"nan_if_red": 0})
    assert rc == 3
    one_error_line(err, "prediction for B has 1 non-finite pixels (NaN/inf) of 600", tmp_path / "in" / "B" / "im0.png")
    assert tree(out) == ["A.pfm", "A_color.png", "A_disp16.png", "C.pfm", "C_color.png", "C_disp16.png"]
    assert "0 skipped, 1 with a non-finite prediction (exit code 3)" in err


def test_eval_nonfinite_prediction_scored_listed_and_not_saved(tmp_path):
    base = tmp_path / "kitti" / "2015" / "training"
    _kitti(tmp_path / "kitti", n=2)
    img(base / "image_2" / "000001_10.png", red=0)
    out = tmp_path / "res"
    rc, _, err, _ = run_cli(tmp_path, "eval", "--dataset", "KITTI2015", "--root", tmp_path / "kitti", "--out", out,
                            "--save-color", "--submission", "kitti", spec={"nan_if_red": 0})
    assert rc == 3 and "prediction for KITTI2015/000001 has 1 non-finite pixels" in err
    r = json.loads((out / "summary.json").read_text())["datasets"]["KITTI2015"]
    assert r["nonfinite"] == ["000001"] and r["epe"] is None  # an infinite error is not hidden
    assert "000001,inf,0.16666" in (out / "per_image.csv").read_text()  # 1 of 600 pixels is an outlier
    assert tree(out / "KITTI2015") == ["color/000000.png", "submission/disp_0/000000_10.png"]


# ---------------------------------------------------------------- evaluation range


def test_eval_mask_is_the_protocols_192_and_pileup_warns(tmp_path):
    base = tmp_path / "kitti" / "2015" / "training"
    _kitti(tmp_path / "kitti", n=1)
    gt = np.full((20, 30), 4 * 256, np.uint16)
    gt[:10] = 100 * 256  # beyond a 64 px model, inside the protocol's 192
    cv2.imwrite(str(base / "disp_occ_0" / "000000_10.png"), gt)
    out = tmp_path / "res"
    rc, _, err, _ = run_cli(tmp_path, "eval", "--dataset", "KITTI2015", "--root", tmp_path / "kitti", "--out", out,
                            spec={"value": 63.5, "max_disp": 64})
    assert rc == 0, err
    r = json.loads((out / "summary.json").read_text())["datasets"]["KITTI2015"]
    assert r["max_disp"] == 192 and r["model_max_disp"] == 64
    assert r["epe"] == pytest.approx((300 * (100 - 63.5) + 300 * (63.5 - 4)) / 600)  # all 600 pixels scored
    assert "100.0 % of the pixels are within 1 px of the model's max_disp 64" in err
    rc, _, err, _ = run_cli(tmp_path, "eval", "--dataset", "KITTI2015", "--root", tmp_path / "kitti", "--out", out,
                            "--eval-max-disp", 64, spec={"value": 5, "max_disp": 64})
    r = json.loads((out / "summary.json").read_text())["datasets"]["KITTI2015"]
    assert rc == 0 and r["epe"] == pytest.approx(1.0) and "warning" not in err  # only the 300 pixels below 64


# ---------------------------------------------------------------- sizes, pixels, names


def _png_header_only(path, w, h):
    # a valid PNG signature and IHDR declaring w x h, then a tiny IDAT: the size check
    # must refuse it from the header, before any decoding
    ihdr = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)
    chunk = lambda t, d: struct.pack(">I", len(d)) + t + d + struct.pack(">I", zlib.crc32(t + d) & 0xFFFFFFFF)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"\0" * 64))
                     + chunk(b"IEND", b""))
    return path


def test_decoded_pixel_cap(tmp_path):
    left = _png_header_only(tmp_path / "l.png", 20000, 20000)
    right = img(tmp_path / "r.png")
    rc, _, err, calls = run_cli(tmp_path, "infer", left, right, "--out", tmp_path / "out")
    assert rc == 2 and calls == [] and not (tmp_path / "out").exists()
    one_error_line(err, "image is 20000x20000 = 400.0 Mpx, over the limit of 100 Mpx", "1.12 GiB", left)
    # the option lowers (or raises) the cap; a real 30x20 image over a 100-pixel cap
    rc, _, err, _ = run_cli(tmp_path, "infer", img(tmp_path / "l2.png"), right, "--out", tmp_path / "out",
                            "--max-megapixels", 0.0001)
    assert rc == 2
    one_error_line(err, "image is 30x20 = 0.0 Mpx, over the limit of 0.0001 Mpx")


def test_middlebury_scene_name_refused_before_the_run(tmp_path):
    base = tmp_path / "mb" / "MiddEval3" / "trainingH"
    for scene in ("Piano", "My Scene"):
        img(base / scene / "im0.png")
        img(base / scene / "im1.png")
        fileio.write_pfm(base / scene / "disp0GT.pfm", np.full((20, 30), 4.0, np.float32))
        cv2.imwrite(str(base / scene / "mask0nocc.png"), np.full((20, 30), 255, np.uint8))
    rc, _, err, calls = run_cli(tmp_path, "eval", "--dataset", "Middlebury", "--root", tmp_path / "mb",
                                "--out", tmp_path / "res", "--submission", "middlebury")
    assert rc == 2 and calls == [] and not (tmp_path / "res").exists()
    one_error_line(err, "--submission middlebury: scene 'My Scene' is not a plain file name",
                   base / "My Scene" / "im0.png")
    rc, _, err, calls = run_cli(tmp_path, "eval", "--dataset", "Middlebury", "--root", tmp_path / "mb",
                                "--out", tmp_path / "res", "--submission", "middlebury", "--method", "my-method")
    assert rc == 2 and calls == [] and "letters and digits only" in err


def test_strict_range_for_images_stored_as_0_or_1(tmp_path):
    dark = np.random.default_rng(0).integers(0, 2, (20, 30, 3), dtype=np.uint8)
    cv2.imwrite(str(tmp_path / "l.png"), dark)
    cv2.imwrite(str(tmp_path / "r.png"), dark)
    argv = ["infer", tmp_path / "l.png", tmp_path / "r.png", "--out", tmp_path / "out", "--format", "pfm",
            "--color", "none"]
    rc, _, err, _ = run_cli(tmp_path, *argv)
    assert rc == 0 and "ps-jax: warning: image values are all 0 or 1" in err
    rc, _, err, calls = run_cli(tmp_path, *argv[:-4], "--out", tmp_path / "out2", "--strict-range")
    assert rc == 2 and calls == [] and not (tmp_path / "out2").exists()
    one_error_line(err, "image values are all 0 or 1", tmp_path / "l.png")


def test_sizes_over_the_memory_limit_stop_or_are_skipped(tmp_path):
    for s, (h, w) in (("A", (20, 30)), ("B", (40, 60)), ("C", (40, 60)), ("D", (20, 30))):
        img(tmp_path / "in" / s / "im0.png", h, w)
        img(tmp_path / "in" / s / "im1.png", h, w)
    out = tmp_path / "out"
    argv = ["infer", tmp_path / "in", "--out", out, "--format", "pfm", "--color", "none", "--max-memory", 1000]
    spec = {"memory_per_pixel": 1}  # 600 bytes for 30x20, 2400 for 60x40
    rc, _, err, calls = run_cli(tmp_path, *argv, spec=spec)
    assert rc == 2 and not out.exists() and [c[0] for c in calls] == ["load"]  # refused before any predict
    one_error_line(err, "a 60x40 pair needs about 2400 bytes, over 1000", tmp_path / "in" / "B" / "im0.png")
    rc, _, err, _ = run_cli(tmp_path, *argv, "--skip-bad", spec=spec)
    assert rc == 3 and tree(out) == ["A.pfm", "D.pfm"]
    assert "skipped B: a 60x40 pair needs about 2400 bytes" in err and "skipped C: a 60x40 pair" in err
    assert "2 skipped, 0 with a non-finite prediction (exit code 3)" in err


def test_input_scale_is_checked_before_loading_and_named_in_the_banner(tmp_path):
    left, right = img(tmp_path / "l.png", 64, 128), img(tmp_path / "r.png", 64, 128, seed=1)
    rc, _, err, calls = run_cli(tmp_path, "infer", left, right, "--out", tmp_path / "out", "--input-scale", "9")
    assert rc == 2 and not (tmp_path / "out").exists()
    one_error_line(err, "--input-scale must be in [0.25, 4], got 9.0")
    assert not [c for c in calls if c[0] == "load"]
    # the range is stated in the input's pixels: 160 at 1.25x covers 128
    rc, out, err, _ = run_cli(tmp_path, "infer", left, right, "--out", tmp_path / "out", "--input-scale", "1.25",
                              spec={"max_disp": 160})
    assert rc == 0, err
    assert "model: standin (max_disp 128, input scale 1.25, dtype float32, iters 32)" in out


# ---------------------------------------------------------------- real model: memory estimate


def test_huge_pair_refused_by_the_memory_estimate(tmp_path):
    # 4000x6000 zeros compress to a small PNG; the tiny default model would need ~100 GiB
    z = np.zeros((4000, 6000, 3), np.uint8)
    cv2.imwrite(str(tmp_path / "l.png"), z)
    cv2.imwrite(str(tmp_path / "r.png"), z)
    rc, _, err, _ = run_cli(tmp_path, "infer", tmp_path / "l.png", tmp_path / "r.png", "--out", tmp_path / "out",
                            real=True)
    assert rc == 2 and not (tmp_path / "out").exists()
    # the package weights run at 1.25x: 7500x5000, padded to 7520x5024
    line = one_error_line(err, "a 6000x4000 pair (at 1.25x, padded 7520x5024) needs about", "by the memory estimate",
                          "--max-memory", tmp_path / "l.png")
    assert "Traceback" not in err and "RESOURCE_EXHAUSTED" not in err
    # a small pair under an explicit limit below its estimate
    img(tmp_path / "s0.png", 64, 128)
    img(tmp_path / "s1.png", 64, 128, seed=1)
    rc, _, err, _ = run_cli(tmp_path, "infer", tmp_path / "s0.png", tmp_path / "s1.png", "--out", tmp_path / "o2",
                            "--max-memory", "1M", real=True)
    assert rc == 2 and not (tmp_path / "o2").exists()
    one_error_line(err, "a 128x64 pair (at 1.25x, padded 160x96) needs about", "over 1.0 MiB (the given limit)")
