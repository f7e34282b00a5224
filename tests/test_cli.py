"""Command line: input resolution, outputs, timings, error handling.

Most tests use a stand-in model (a constant prediction) so that the CLI's own
logic is checked exactly and fast; the tests at the end run the real model
with the tiny fixture checkpoint on the Motorcycle pair.
"""

import csv
import json
import re
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pytest

import ps_jax
from conftest import TINY, require_ref
from ps_jax import cli, fileio
from ps_jax.cli import inputs, outputs
from ps_jax.examples import load_motorcycle


# ---------------------------------------------------------------- stand-in model


class ConstModel:
    """Predicts a constant disparity; records calls."""

    name = "const"
    trained = False

    def __init__(self, value=5.0, max_disp=192):
        self.value = value
        self.config = SimpleNamespace(max_disp=max_disp)
        self.calls = []

    def padded_shape(self, h, w):
        return -(-h // 32) * 32, -(-w // 32) * 32

    def predict(self, left, right, iters=32, **options):
        if left.shape != right.shape:
            raise ValueError("left and right differ in shape")
        self.calls.append((left.shape, iters))
        return np.full(left.shape[:2], self.value, np.float32)


@pytest.fixture
def fake(monkeypatch):
    model = ConstModel()
    seen = {}

    def load_model(path=None, preset=None, max_disp=None, dtype="float32"):
        seen.update(path=path, preset=preset, max_disp=max_disp, dtype=dtype)
        return model

    monkeypatch.setattr(ps_jax, "load_model", load_model, raising=False)
    model.load_args = seen
    return model


def _img(path, h=20, w=30, seed=0):
    path.parent.mkdir(parents=True, exist_ok=True)
    rgb = np.random.default_rng(seed).integers(0, 256, (h, w, 3), dtype=np.uint8)
    cv2.imwrite(str(path), rgb[..., ::-1])
    return path


def _run(capsys, *argv):
    rc = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


def _assert_error(rc, err, *fragments):
    assert rc == 2
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("ps-jax: error: ")
    for f in fragments:
        assert str(f) in lines[0]


def _no_leftovers(root):
    assert not [p for p in Path(root).rglob("*") if p.name.endswith(".tmp")]


# ---------------------------------------------------------------- infer, stand-in model


def test_infer_pair_writes_all_formats_and_timings(tmp_path, capsys, fake):
    left, right = _img(tmp_path / "l.png"), _img(tmp_path / "r.png", seed=1)
    out = tmp_path / "out"
    rc, stdout, err = _run(capsys, "infer", left, right, "--out", out, "--format", "pfm,png16,npy",
                           "--iters", 3, "--dtype", "bfloat16", "--max-disp", 256)
    assert rc == 0, err
    assert fake.load_args == {"path": None, "preset": None, "max_disp": 256, "dtype": "bfloat16"}
    assert sorted(p.name for p in out.iterdir()) == ["l.npy", "l.pfm", "l_color.png", "l_disp16.png"]
    np.testing.assert_array_equal(fileio.read_pfm(out / "l.pfm"), np.full((20, 30), 5.0, np.float32))
    np.testing.assert_array_equal(np.load(out / "l.npy"), np.full((20, 30), 5.0, np.float32))
    d16, valid = fileio.read_kitti_png(out / "l_disp16.png")
    assert (d16 == 5.0).all() and valid.all()
    assert fileio.read_image(out / "l_color.png").shape == (20, 30, 3)
    # first call of the padded shape is compile time, then one timed rerun
    assert fake.calls == [((20, 30, 3), 3), ((20, 30, 3), 3)]
    assert "compile (first call, 32x32 padded):" in stdout
    assert re.search(r"time per pair, excluding compile: \d+\.\d+ s \(mean of 1, iters 3\)", stdout)
    assert "UNTRAINED" in stdout
    assert err == ""


def test_infer_folders_scenes_kitti_and_globs(tmp_path, capsys, fake):
    # folder of Middlebury-style scenes
    for s in ("Piano", "Adirondack"):
        _img(tmp_path / "mb" / s / "im0.png")
        _img(tmp_path / "mb" / s / "im1.png")
    rc, _, err = _run(capsys, "infer", tmp_path / "mb", "--out", tmp_path / "o1", "--format", "pfm", "--color", "none")
    assert rc == 0, err
    assert sorted(p.name for p in (tmp_path / "o1").iterdir()) == ["Adirondack.pfm", "Piano.pfm"]
    # a single scene folder
    rc, _, _ = _run(capsys, "infer", tmp_path / "mb" / "Piano", "--out", tmp_path / "o1b", "--format", "pfm",
                    "--color", "none")
    assert rc == 0 and [p.name for p in (tmp_path / "o1b").iterdir()] == ["Piano.pfm"]
    # KITTI folder
    for fid in ("000000_10", "000001_10"):
        _img(tmp_path / "kitti" / "image_2" / f"{fid}.png")
        _img(tmp_path / "kitti" / "image_3" / f"{fid}.png")
    rc, _, _ = _run(capsys, "infer", tmp_path / "kitti", "--out", tmp_path / "o2", "--format", "png16",
                    "--color", "none")
    assert rc == 0
    assert sorted(p.name for p in (tmp_path / "o2").iterdir()) == ["000000_10_disp16.png", "000001_10_disp16.png"]
    # two folders, and two globs with equal stems in different folders
    rc, _, _ = _run(capsys, "infer", tmp_path / "kitti" / "image_2", tmp_path / "kitti" / "image_3",
                    "--out", tmp_path / "o3", "--format", "npy", "--color", "none")
    assert rc == 0 and len(list((tmp_path / "o3").iterdir())) == 2
    for seq in ("a", "b"):
        _img(tmp_path / "sf" / seq / "left" / "0006.png")
        _img(tmp_path / "sf" / seq / "right" / "0006.png")
    rc, _, _ = _run(capsys, "infer", str(tmp_path / "sf" / "*" / "left" / "*.png"),
                    str(tmp_path / "sf" / "*" / "right" / "*.png"), "--out", tmp_path / "o4", "--format", "pfm",
                    "--color", "none")
    assert rc == 0
    assert sorted(p.name for p in (tmp_path / "o4").iterdir()) == ["a_left_0006.pfm", "b_left_0006.pfm"]
    # shapes seen once each: 2 scenes + 1 + 2 + 2 + 2 pairs, all one padded shape per run -> one rerun per run
    assert len(fake.calls) == 9 + 5


def test_infer_with_gt_error_map_and_scores(tmp_path, capsys, fake):
    left, right = _img(tmp_path / "im0.png"), _img(tmp_path / "im1.png")
    gt = np.full((20, 30), 4.0, np.float32)
    gt[:, :10] = np.inf  # no GT there
    gt[0, 10:] = 9.0  # |5-9| = 4 > 3: outliers, 20 of 400 valid pixels
    fileio.write_pfm(tmp_path / "gt.pfm", gt)
    out = tmp_path / "out"
    rc, stdout, err = _run(capsys, "infer", left, right, "--gt", tmp_path / "gt.pfm", "--out", out, "--no-retime")
    assert rc == 0, err
    assert len(fake.calls) == 1  # --no-retime
    # name from the scene folder because the file is im0
    name = tmp_path.name
    assert f"{name}: EPE {(380 * 1 + 20 * 4) / 400:.3f} px, Bad-3 5.00 %" in stdout
    emap = fileio.read_image(out / f"{name}_error.png")
    assert tuple(emap[5, 0]) == fileio.ERROR_COLORS["no_gt"]
    assert tuple(emap[5, 20]) == fileio.ERROR_COLORS["good"]
    assert tuple(emap[0, 20]) == fileio.ERROR_COLORS["outlier"]


# ---------------------------------------------------------------- bad input


def test_missing_left_file(tmp_path, capsys, fake):
    right = _img(tmp_path / "r.png")
    rc, out, err = _run(capsys, "infer", tmp_path / "nope.png", right, "--out", tmp_path / "out")
    _assert_error(rc, err, "left input not found", tmp_path / "nope.png")
    assert not (tmp_path / "out").exists() and fake.calls == []


def test_unreadable_image(tmp_path, capsys, fake):
    (tmp_path / "l.png").write_bytes(b"\x89PNG broken")
    right = _img(tmp_path / "r.png")
    rc, _, err = _run(capsys, "infer", tmp_path / "l.png", right, "--out", tmp_path / "out")
    _assert_error(rc, err, "cannot decode image", tmp_path / "l.png")
    assert not (tmp_path / "out").exists()


def test_pair_of_different_sizes(tmp_path, capsys, fake):
    left, right = _img(tmp_path / "l.png"), _img(tmp_path / "r.png", w=31)
    rc, _, err = _run(capsys, "infer", left, right, "--out", tmp_path / "out")
    _assert_error(rc, err, "left image is 30x20 but right image is 31x20", right)
    assert not (tmp_path / "out").exists() and fake.calls == []


def test_empty_directory_and_count_mismatch(tmp_path, capsys, fake):
    (tmp_path / "L").mkdir()
    (tmp_path / "R").mkdir()
    rc, _, err = _run(capsys, "infer", tmp_path / "L", tmp_path / "R", "--out", tmp_path / "out")
    _assert_error(rc, err, "no left images in folder", tmp_path / "L")
    _img(tmp_path / "L" / "a.png")
    _img(tmp_path / "L" / "b.png")
    _img(tmp_path / "R" / "a.png")
    rc, _, err = _run(capsys, "infer", tmp_path / "L", tmp_path / "R", "--out", tmp_path / "out")
    _assert_error(rc, err, "2 left images but 1 right images", tmp_path / "R")
    (tmp_path / "E").mkdir()
    rc, _, err = _run(capsys, "infer", tmp_path / "E", "--out", tmp_path / "out")
    _assert_error(rc, err, "no im0.png/im1.png scenes", tmp_path / "E")
    rc, _, err = _run(capsys, "infer", str(tmp_path / "L" / "*.jpg"), tmp_path / "R", "--out", tmp_path / "out")
    _assert_error(rc, err, "no left files match the pattern")
    assert not (tmp_path / "out").exists()


def test_scene_without_right_image(tmp_path, capsys, fake):
    _img(tmp_path / "S" / "im0.png")
    rc, _, err = _run(capsys, "infer", tmp_path / "S", "--out", tmp_path / "out")
    _assert_error(rc, err, "right image im1.png not found", tmp_path / "S" / "im1.png")


def test_gt_of_wrong_size(tmp_path, capsys, fake):
    left, right = _img(tmp_path / "l.png"), _img(tmp_path / "r.png")
    fileio.write_pfm(tmp_path / "gt.pfm", np.zeros((10, 10), np.float32))
    rc, _, err = _run(capsys, "infer", left, right, "--gt", tmp_path / "gt.pfm", "--out", tmp_path / "out")
    _assert_error(rc, err, "ground truth is 10x10 but the images are 30x20", tmp_path / "gt.pfm")
    assert not (tmp_path / "out").exists() and fake.calls == []


def test_missing_checkpoint(tmp_path, capsys, fake):
    left, right = _img(tmp_path / "l.png"), _img(tmp_path / "r.png")
    rc, _, err = _run(capsys, "infer", "--checkpoint", tmp_path / "w.safetensors", left, right,
                      "--out", tmp_path / "out")
    _assert_error(rc, err, "checkpoint not found", tmp_path / "w.safetensors")
    rc, _, err = _run(capsys, "demo", "--checkpoint", tmp_path / "w.safetensors", "--out", tmp_path / "out")
    _assert_error(rc, err, "checkpoint not found")
    assert not (tmp_path / "out").exists()


def test_checkpoint_rejected_by_loader(tmp_path, capsys, monkeypatch):
    def load_model(path=None, **kw):
        raise ValueError("checkpoint does not fit:\n  missing: stem.conv.weight\n  unexpected: foo")

    monkeypatch.setattr(ps_jax, "load_model", load_model, raising=False)
    ckpt = tmp_path / "w.safetensors"
    ckpt.write_bytes(b"x")
    left, right = _img(tmp_path / "l.png"), _img(tmp_path / "r.png")
    rc, _, err = _run(capsys, "infer", "--checkpoint", ckpt, left, right, "--out", tmp_path / "out")
    _assert_error(rc, err, "cannot load checkpoint: checkpoint does not fit: missing: stem.conv.weight", ckpt)
    assert not (tmp_path / "out").exists()


def test_bad_pair_found_before_the_model_loads(tmp_path, capsys, fake):
    for s in ("A", "B"):
        _img(tmp_path / "in" / s / "im0.png")
        _img(tmp_path / "in" / s / "im1.png")
    (tmp_path / "in" / "B" / "im1.png").write_bytes(b"garbage")
    out = tmp_path / "out"
    rc, _, err = _run(capsys, "infer", tmp_path / "in", "--out", out, "--format", "pfm", "--color", "none")
    _assert_error(rc, err, "cannot decode image", tmp_path / "in" / "B" / "im1.png", "--skip-bad")
    # pair A was not run either: the check of every input comes first
    assert not out.exists() and fake.calls == [] and fake.load_args == {}
    _no_leftovers(tmp_path)


def test_failure_mid_run_keeps_only_complete_files(tmp_path, capsys, fake):
    for s in ("A", "B"):
        _img(tmp_path / "in" / s / "im0.png")
        _img(tmp_path / "in" / s / "im1.png", seed=3 if s == "B" else 0)
    predict = fake.predict

    def fails_on_b(left, right, iters=32, **kw):
        if left[0, 0, 0] != right[0, 0, 0]:  # pair B (its right image differs)
            raise ValueError("simulated failure")
        return predict(left, right, iters, **kw)

    fake.predict = fails_on_b
    out = tmp_path / "out"
    rc, _, err = _run(capsys, "infer", tmp_path / "in", "--out", out, "--format", "pfm", "--color", "none")
    _assert_error(rc, err, "simulated failure", tmp_path / "in" / "B" / "im0.png")
    assert [p.name for p in out.iterdir()] == ["A.pfm"]
    assert fileio.read_pfm(out / "A.pfm").shape == (20, 30)
    _no_leftovers(tmp_path)


def test_usage_errors_are_one_line(tmp_path, capsys, fake):
    rc, _, err = _run(capsys, "infer", "--bogus", "a", "b")
    _assert_error(rc, err, "unrecognized arguments: --bogus")
    left, right = _img(tmp_path / "l.png"), _img(tmp_path / "r.png")
    rc, _, err = _run(capsys, "infer", left, right, "--format", "pfm,tiff", "--out", tmp_path / "out")
    _assert_error(rc, err, "unknown format 'tiff'")
    rc, _, err = _run(capsys, "infer", left, right, "--iters", 0)
    _assert_error(rc, err, "--iters must be at least 1")
    (tmp_path / "file").write_text("x")
    rc, _, err = _run(capsys, "infer", left, right, "--out", tmp_path / "file")
    _assert_error(rc, err, "output path exists and is not a folder")
    rc, _, err = _run(capsys, "infer", left)
    _assert_error(rc, err, "a single input must be a folder", left)


# ---------------------------------------------------------------- eval, stand-in model


def _kitti_tree(root, n=2, h=20, w=30):
    base = root / "2015" / "training"
    for i in range(n):
        fid = f"{i:06d}_10.png"
        _img(base / "image_2" / fid, h, w, seed=i)
        _img(base / "image_3" / fid, h, w, seed=i + 9)
        gt = np.zeros((h, w), np.uint16)
        if i == 0:
            gt[:10] = 4 * 256  # error 1 px for the const-5 model
            gt[10:] = 9 * 256  # error 4 px -> bad at 3 px
            gt[10:, :15] = 0
        # frame 1 has no valid pixel at all: reported and excluded
        base.joinpath("disp_occ_0").mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(base / "disp_occ_0" / fid), gt)


def test_eval_table_json_csv_and_outputs(tmp_path, capsys, fake):
    _kitti_tree(tmp_path / "kitti")
    out = tmp_path / "res"
    rc, stdout, err = _run(capsys, "eval", "--dataset", "KITTI2015", "--root", tmp_path / "kitti", "--out", out,
                           "--save-pred", "--save-color", "--save-errormap", "--submission", "kitti", "--iters", 4)
    assert rc == 0, err
    # frame 0: 300 px error 1, 150 px error 4 -> EPE 2.0, Bad-3 = 150/450
    epe, bad = (300 * 1 + 150 * 4) / 450, 100 * 150 / 450
    # D1: error > 3 px and > 5 % of gt; gt is small here, so D1 = Bad-3
    assert f"| KITTI2015 | all | 1/2 | 1 | 0 | {epe:.3f} | {bad:.2f} | 3 | {bad:.2f} |" in stdout
    summary = json.loads((out / "summary.json").read_text())
    r = summary["datasets"]["KITTI2015"]
    assert r["epe"] == pytest.approx(epe) and r["bad"] == pytest.approx(bad)
    assert r["excluded"] == ["000001"] and r["threshold"] == 3.0 and r["mask"] == "all" and r["max_disp"] == 192
    assert summary["iters"] == 4 and summary["model"]["trained"] is False
    rows = list(csv.DictReader((out / "per_image.csv").open()))
    assert [(x["name"], x["excluded"]) for x in rows] == [("000000", "False"), ("000001", "True")]
    assert float(rows[0]["bad"]) == pytest.approx(bad) and rows[1]["epe"] == ""
    assert float(rows[0]["seconds"]) >= 0
    k = out / "KITTI2015"
    assert sorted(p.relative_to(k).as_posix() for p in k.rglob("*") if p.is_file()) == [
        "color/000000.png", "color/000001.png", "errormap/000000.png", "errormap/000001.png",
        "pred/000000.pfm", "pred/000001.pfm",
        "submission/disp_0/000000_10.png", "submission/disp_0/000001_10.png",
    ]
    np.testing.assert_array_equal(fileio.read_pfm(k / "pred" / "000000.pfm"), np.full((20, 30), 5.0, np.float32))
    _no_leftovers(out)


def test_eval_overrides_and_named_roots(tmp_path, capsys, fake):
    _kitti_tree(tmp_path / "kitti", n=1)
    rc, stdout, _ = _run(capsys, "eval", "--dataset", "kitti2015", "--root", f"KITTI2015={tmp_path / 'kitti'}",
                         "--threshold", 0.5, "--limit", 1)
    assert rc == 0
    assert f"| KITTI2015 | all | 1/1 | 0 | 0 | {2.0:.3f} | 100.00 | 0.5 |" in stdout


@pytest.mark.parametrize("argv, fragments", [
    (["--dataset", "Sintel"], ["unknown dataset 'Sintel'"]),
    (["--dataset", "ETH3D", "--submission", "kitti"], ["--submission kitti does not apply to ETH3D"]),
    (["--dataset", "KITTI2015", "--save-pred"], ["need --out"]),
    (["--dataset", "KITTI2015"], ["dataset root does not exist", "2015/training/image_2/*_10.png"]),
])
def test_eval_bad_input(tmp_path, capsys, fake, argv, fragments):
    rc, _, err = _run(capsys, "eval", "--root", tmp_path / "missing", *argv)
    _assert_error(rc, err, *fragments)
    assert fake.calls == [] and list(tmp_path.iterdir()) == []


def test_eval_empty_root(tmp_path, capsys, fake):
    (tmp_path / "eth").mkdir()
    rc, _, err = _run(capsys, "eval", "--dataset", "ETH3D", "--root", tmp_path / "eth", "--out", tmp_path / "res")
    _assert_error(rc, err, "no files match two_view_training/*/im0.png", tmp_path / "eth")
    assert not (tmp_path / "res").exists()


# ---------------------------------------------------------------- real model (tiny fixture)


@pytest.fixture(scope="module")
def tiny_ckpt():
    return require_ref(TINY / "promptstereo_tiny.safetensors")


@pytest.fixture(scope="module")
def motorcycle():
    pytest.importorskip("skimage", reason="the Motorcycle pair ships with scikit-image")
    return load_motorcycle()


def test_real_infer_motorcycle(tmp_path, capsys, tiny_ckpt, motorcycle):
    left, right, gt = motorcycle
    fileio.write_png(tmp_path / "left.png", left)
    fileio.write_png(tmp_path / "right.png", right)
    fileio.write_pfm(tmp_path / "gt.pfm", gt)
    out = tmp_path / "out"
    rc, stdout, err = _run(capsys, "infer", "--checkpoint", tiny_ckpt, "--iters", 2, "--format", "pfm,png16,npy",
                           "--gt", tmp_path / "gt.pfm", tmp_path / "left.png", tmp_path / "right.png", "--out", out)
    assert rc == 0, err
    d = fileio.read_pfm(out / "left.pfm")
    assert d.shape == (500, 741) and np.isfinite(d).all()
    np.testing.assert_array_equal(np.load(out / "left.npy"), d)
    d16, _ = fileio.read_kitti_png(out / "left_disp16.png")
    assert d16.shape == (500, 741) and np.abs(d16 - np.clip(d, 1 / 256, None)).max() <= 0.5 / 256 + 1e-6
    assert fileio.read_image(out / "left_color.png").shape == (500, 741, 3)
    assert fileio.read_image(out / "left_error.png").shape == (500, 741, 3)
    assert "compile (first call, 512x768 padded):" in stdout
    assert re.search(r"time per pair, excluding compile: \d+\.\d+ s", stdout)
    assert re.search(r"left: EPE \d+\.\d+ px, Bad-3 \d+\.\d+ %", stdout)
    _no_leftovers(tmp_path)


def test_real_demo(tmp_path, capsys, tiny_ckpt, motorcycle):
    out = tmp_path / "demo"
    rc, stdout, err = _run(capsys, "demo", "--checkpoint", tiny_ckpt, "--iters", 2, "--out", out)
    assert rc == 0, err
    assert sorted(p.name for p in out.iterdir()) == [
        "motorcycle.pfm", "motorcycle_color.png", "motorcycle_disp16.png", "motorcycle_error.png",
    ]
    d = fileio.read_pfm(out / "motorcycle.pfm")
    assert d.shape == (500, 741) and np.isfinite(d).all()
    m = re.search(r"EPE: (\d+\.\d+) px, Bad-2: (\d+\.\d+) %", stdout)
    assert m and float(m.group(1)) >= 0 and 0 <= float(m.group(2)) <= 100
    assert "max_disp" in stdout and "time per pair, excluding compile" in stdout


def test_real_checkpoint_that_does_not_fit(tmp_path, capsys, tiny_ckpt, motorcycle):
    from safetensors.numpy import load_file, save_file

    tensors = load_file(str(tiny_ckpt))
    dropped = sorted(tensors)[0]
    del tensors[dropped]
    bad = tmp_path / "bad.safetensors"
    save_file(tensors, str(bad), metadata={"format": "pt"})
    left, right, _ = motorcycle
    fileio.write_png(tmp_path / "l.png", left)
    fileio.write_png(tmp_path / "r.png", right)
    rc, _, err = _run(capsys, "infer", "--checkpoint", bad, tmp_path / "l.png", tmp_path / "r.png",
                      "--out", tmp_path / "out")
    _assert_error(rc, err, bad)
    assert not (tmp_path / "out").exists()
    garbage = tmp_path / "garbage.safetensors"
    garbage.write_bytes(b"not a checkpoint at all")
    rc, _, err = _run(capsys, "infer", "--checkpoint", garbage, tmp_path / "l.png", tmp_path / "r.png",
                      "--out", tmp_path / "out")
    _assert_error(rc, err, "cannot load checkpoint", garbage)
    assert not (tmp_path / "out").exists()


# ---------------------------------------------------------------- option parsing and output checks


def test_parse_bytes():
    assert inputs.parse_bytes("8G") == 8 * 2 ** 30 and inputs.parse_bytes("512m") == 512 * 2 ** 20
    assert inputs.parse_bytes("1.5TiB") == int(1.5 * 2 ** 40) and inputs.parse_bytes("1000") == 1000
    for bad in ("abc", "-1G", "0", "nanG"):
        with pytest.raises(cli.CLIError, match="--max-memory"):
            inputs.parse_bytes(bad)


def test_check_outputs_sees_links_and_duplicates(tmp_path):
    src = _img(tmp_path / "in" / "l.png")
    out = tmp_path / "out"
    out.mkdir()
    (out / "hard.png").hardlink_to(src)
    (out / "soft.png").symlink_to(src)
    for name in ("hard.png", "soft.png"):
        with pytest.raises(cli.CLIError, match=f"output {out / name} would overwrite the input {src}"):
            outputs.check_outputs([out / "x.pfm", out / name], [src])
    with pytest.raises(cli.CLIError, match="two outputs would be written to the same file"):
        outputs.check_outputs([out / "a.pfm", out / "." / "a.pfm"], [src])
    outputs.check_outputs([out / "a.pfm", out / "a.png"], [src])  # no conflict: no error
