"""Depth, point clouds, calibration files, pictures and --scale: through the command line
with stand-in models (files written, read back, values checked) and the library pieces."""

import io as stdio
import re
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pytest

import ps_jax
from ps_jax import cli, colormap, fileio, geometry
from ps_jax.progress import Progress

MIDDLEBURY_CALIB = """cam0=[4161.221 0 1445.577; 0 4161.221 984.686; 0 0 1]
cam1=[4161.221 0 1654.636; 0 4161.221 984.686; 0 0 1]
doffs=209.059
baseline=176.252
width=2880
height=1988
ndisp=280
isint=0
vmin=33
vmax=218
dyavg=0
dymax=0
"""

KITTI_CAM_TO_CAM = """calib_time: 09-Jan-2012 13:57:47
corner_dist: 9.950000e-02
S_02: 1.392000e+03 5.120000e+02
K_02: 9.597910e+02 0.000000e+00 6.960217e+02 0.000000e+00 9.569251e+02 2.241806e+02 0.000000e+00 0.000000e+00 1.000000e+00
R_rect_02: 9.998817e-01 1.511453e-02 -2.841595e-03 -1.511724e-02 9.998853e-01 -9.338510e-04 2.827154e-03 9.766976e-04 9.999955e-01
P_rect_02: 7.215377e+02 0.000000e+00 6.095593e+02 4.485728e+01 0.000000e+00 7.215377e+02 1.728540e+02 2.163791e-01 0.000000e+00 0.000000e+00 1.000000e+00 2.745884e-03
S_rect_03: 1.242000e+03 3.750000e+02
P_rect_03: 7.215377e+02 0.000000e+00 6.095593e+02 -3.395242e+02 0.000000e+00 7.215377e+02 1.728540e+02 2.199936e+00 0.000000e+00 0.000000e+00 1.000000e+00 2.729905e-03
"""

KITTI_FRAME = """P0: 7.215377000000e+02 0.000000000000e+00 6.095593000000e+02 0.000000000000e+00 0.000000000000e+00 7.215377000000e+02 1.728540000000e+02 0.000000000000e+00 0.000000000000e+00 0.000000000000e+00 1.000000000000e+00 0.000000000000e+00
P1: 7.215377000000e+02 0.000000000000e+00 6.095593000000e+02 -3.875744000000e+02 0.000000000000e+00 7.215377000000e+02 1.728540000000e+02 0.000000000000e+00 0.000000000000e+00 0.000000000000e+00 1.000000000000e+00 0.000000000000e+00
P2: 7.215377000000e+02 0.000000000000e+00 6.095593000000e+02 4.485728000000e+01 0.000000000000e+00 7.215377000000e+02 1.728540000000e+02 2.163791000000e-01 0.000000000000e+00 0.000000000000e+00 1.000000000000e+00 2.745884000000e-03
P3: 7.215377000000e+02 0.000000000000e+00 6.095593000000e+02 -3.395242000000e+02 0.000000000000e+00 7.215377000000e+02 1.728540000000e+02 2.199936000000e+00 0.000000000000e+00 0.000000000000e+00 1.000000000000e+00 2.729905000000e-03
R0_rect: 9.999239000000e-01 9.837760000000e-03 -7.445048000000e-03 -9.869795000000e-03 9.999421000000e-01 -4.278459000000e-03 7.402527000000e-03 4.351614000000e-03 9.999631000000e-01
Tr_velo_to_cam: 7.533745000000e-03 -9.999714000000e-01 -6.166020000000e-04 -4.069766000000e-03 1.480249000000e-02 7.280733000000e-04 -9.998902000000e-01 -7.631618000000e-02 9.998621000000e-01 7.523790000000e-03 1.480755000000e-02 -2.717806000000e-01
"""
KITTI_BASELINE = (44.85728 + 339.5242) / 721.5377


class RampModel:
    """Predicts ``disparity[v, u] = offset + slope * u``; records input shapes."""

    name = "ramp"
    trained = False

    def __init__(self, offset=5.0, slope=0.0, memory_per_pixel=10):
        self.offset, self.slope, self.per_pixel = offset, slope, memory_per_pixel
        self.config = SimpleNamespace(max_disp=192)
        self.shapes = []

    def padded_shape(self, h, w):
        return -(-h // 32) * 32, -(-w // 32) * 32

    def check_memory(self, h, w, batch=1, max_memory=None):
        need = self.per_pixel * h * w * batch
        if max_memory is not None and need > max_memory:
            raise ValueError(f"{w}x{h} needs {need} bytes")
        return need

    def predict(self, left, right, iters=32, **options):
        self.shapes.append(left.shape)
        h, w = left.shape[:2]
        return np.broadcast_to(self.offset + self.slope * np.arange(w, dtype=np.float32), (h, w)).copy()


@pytest.fixture
def model(monkeypatch):
    m = RampModel()
    monkeypatch.setattr(ps_jax, "load_model", lambda **kw: m, raising=False)
    return m


def _img(path, h=20, w=30, seed=0):
    path.parent.mkdir(parents=True, exist_ok=True)
    rgb = np.random.default_rng(seed).integers(2, 256, (h, w, 3), dtype=np.uint8)
    cv2.imwrite(str(path), rgb[..., ::-1])
    return rgb


def _run(capsys, *argv):
    rc = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


# ---------------------------------------------------------------- calibration files


def test_middlebury_calib_txt():
    c = geometry.parse_middlebury_calib(MIDDLEBURY_CALIB)
    assert (c.fx, c.fy, c.cx, c.cy, c.width) == (4161.221, 4161.221, 1445.577, 984.686, 2880)
    assert c.baseline == pytest.approx(0.176252) and c.doffs == 209.059
    # the dataset's formula, in mm: Z = baseline * f / (d + doffs)
    z = geometry.depth_from_disparity(np.array([[100.0, 0.0, -209.059, -300.0]]), c)
    assert z[0, 0] == pytest.approx(176.252 * 4161.221 / (100 + 209.059) / 1000, rel=1e-6)
    assert z[0, 1] == pytest.approx(176.252 * 4161.221 / 209.059 / 1000, rel=1e-6)  # d = 0 still has depth
    assert np.isnan(z[0, 2]) and np.isnan(z[0, 3])  # d + doffs <= 0


def test_kitti_calibrations_both_formats(tmp_path):
    for text in (KITTI_CAM_TO_CAM, KITTI_FRAME):
        f = tmp_path / "calib.txt"
        f.write_text(text)
        c = geometry.read_calibration(f)
        assert (c.fx, c.fy, c.cx, c.cy) == (721.5377, 721.5377, 609.5593, 172.854)
        assert c.baseline == pytest.approx(KITTI_BASELINE, rel=1e-9) and 0.53 < c.baseline < 0.54
        assert c.doffs == 0


def test_intrinsics_specs_and_errors(tmp_path):
    c = geometry.parse_intrinsics("700,710.5,320,240")
    assert (c.fx, c.fy, c.cx, c.cy, c.baseline) == (700, 710.5, 320, 240, None)
    (tmp_path / "K.txt").write_text("700 0 320\n0 710.5 240\n0 0 1\n")
    assert geometry.parse_intrinsics(str(tmp_path / "K.txt")) == geometry.Calibration(
        700, 710.5, 320, 240, source=str(tmp_path / "K.txt"))
    with pytest.raises(geometry.CalibrationError, match="4 numbers"):
        geometry.parse_intrinsics("700,700,320")
    (tmp_path / "bad.txt").write_text("700 0 320\n0 700 240\n")
    with pytest.raises(geometry.CalibrationError, match="9 numbers"):
        geometry.read_calibration(tmp_path / "bad.txt")
    with pytest.raises(geometry.CalibrationError, match="positive"):
        geometry.parse_intrinsics("-700,700,320,240")


# ---------------------------------------------------------------- depth and point clouds via the CLI


def test_depth_and_ply_from_intrinsics(tmp_path, capsys, model):
    fx, fy, cx, cy, b = 100.0, 110.0, 14.5, 9.5, 0.25
    model.offset, model.slope = -1.0, 1.0  # disparity u - 1: column 0 negative, column 1 zero -> no depth
    left = _img(tmp_path / "l.png")
    _img(tmp_path / "r.png", seed=1)
    out = tmp_path / "out"
    rc, stdout, err = _run(capsys, "infer", tmp_path / "l.png", tmp_path / "r.png", "--out", out,
                           "--intrinsics", f"{fx},{fy},{cx},{cy}", "--baseline", b,
                           "--depth-format", "npy,pfm,png16", "--ply", "--format", "npy")
    assert rc == 0, err
    u = np.arange(30, dtype=np.float64)
    want = np.broadcast_to(np.where(u - 1 > 0, fx * b / np.maximum(u - 1, 1e-9), np.nan), (20, 30))
    z = np.load(out / "l_depth.npy")
    assert np.isnan(z[:, :2]).all()
    np.testing.assert_allclose(z[:, 2:], want[:, 2:], rtol=1e-6)
    zp = fileio.read_pfm(out / "l_depth.pfm")
    assert np.isinf(zp[:, :2]).all()
    np.testing.assert_allclose(zp[:, 2:], want[:, 2:], rtol=1e-6)
    mm = cv2.imread(str(out / "l_depth16.png"), cv2.IMREAD_UNCHANGED)
    assert mm.dtype == np.uint16 and (mm[:, :2] == 0).all()
    np.testing.assert_array_equal(mm[:, 2:], np.round(want[:, 2:] * 1000).astype(np.uint16))
    xyz, rgb = geometry.read_ply(out / "l.ply")
    head = (out / "l.ply").read_bytes()[:300].decode("ascii", "replace")
    assert head.startswith("ply\nformat binary_little_endian 1.0\n") and "element vertex 560\n" in head
    assert len(xyz) == 20 * 28
    # the point of pixel (v=3, u=7): depth fx*b/6, x = (7-cx) z/fx, y = (3-cy) z/fy, colour of the left image
    i = 3 * 28 + (7 - 2)
    zz = fx * b / 6
    np.testing.assert_allclose(xyz[i], [(7 - cx) * zz / fx, (3 - cy) * zz / fy, zz], rtol=1e-6)
    np.testing.assert_array_equal(rgb[i], left[3, 7])


def test_ply_cut_and_stride(tmp_path, capsys, model):
    model.offset, model.slope = 1.0, 1.0  # disparity u + 1 -> depth 10 / (u + 1)
    _img(tmp_path / "l.png")
    _img(tmp_path / "r.png", seed=1)
    out = tmp_path / "out"
    rc, _, err = _run(capsys, "infer", tmp_path / "l.png", tmp_path / "r.png", "--out", out, "--format", "none",
                      "--color", "none", "--intrinsics", "10,10,15,10", "--baseline", 1, "--ply",
                      "--max-depth", 1.0, "--ply-stride", 3)
    assert rc == 0, err
    assert sorted(p.name for p in out.iterdir()) == ["l.ply", "l_depth.npy"]  # --intrinsics implies depth
    xyz, _ = geometry.read_ply(out / "l.ply")
    # rows 0,3,..,18 (7); columns 0,3,..,27 with 10/(u+1) <= 1, i.e. u >= 9: 9..27 -> 7 columns
    assert len(xyz) == 7 * 7
    assert xyz[:, 2].max() <= 1.0 and xyz[:, 2].min() == pytest.approx(10 / 28)


def test_constant_disparity_gives_known_depth(tmp_path, capsys, model):
    fx, b, d = 721.5377, 0.54, 37.25
    model.offset = d
    (tmp_path / "K.txt").write_text(f"{fx} 0 15\n0 {fx} 10\n0 0 1\n")
    _img(tmp_path / "l.png")
    _img(tmp_path / "r.png", seed=1)
    rc, _, err = _run(capsys, "infer", tmp_path / "l.png", tmp_path / "r.png", "--out", tmp_path / "o",
                      "--intrinsics", tmp_path / "K.txt", "--baseline", b, "--format", "none", "--color", "none")
    assert rc == 0, err
    z = np.load(tmp_path / "o" / "l_depth.npy")
    np.testing.assert_allclose(z, fx * b / d, rtol=1e-4)


def test_middlebury_scene_calib_and_gt_beside_the_images(tmp_path, capsys, model):
    scene = tmp_path / "Adirondack"
    _img(scene / "im0.png")
    _img(scene / "im1.png", seed=1)
    (scene / "calib.txt").write_text(MIDDLEBURY_CALIB.replace("width=2880", "width=30"))
    fileio.write_pfm(scene / "disp0GT.pfm", np.full((20, 30), 9.0, np.float32))
    model.offset = 10.0
    out = tmp_path / "out"
    rc, stdout, err = _run(capsys, "infer", scene, "--out", out, "--depth", "--format", "none", "--color", "none")
    assert rc == 0, err
    assert f"Adirondack: ground truth {scene / 'disp0GT.pfm'}" in stdout
    assert "Adirondack: EPE 1.000 px, Bad-3 0.00 %" in stdout
    z = np.load(out / "Adirondack_depth.npy")
    np.testing.assert_allclose(z, 176.252 * 4161.221 / (10 + 209.059) / 1000, rtol=1e-6)
    # a calib.txt for other image widths is refused before the model runs
    (scene / "calib.txt").write_text(MIDDLEBURY_CALIB.replace("width=2880", "width=60"))
    n = len(model.shapes)
    rc, _, err = _run(capsys, "infer", scene, "--out", tmp_path / "o3", "--depth")
    assert rc == 2 and "60 px wide but the image is 30 px wide" in err and len(model.shapes) == n
    (scene / "calib.txt").write_text(MIDDLEBURY_CALIB.replace("width=2880", "width=30"))
    # --no-gt ignores it
    rc, stdout, _ = _run(capsys, "infer", scene, "--out", tmp_path / "o2", "--no-gt", "--format", "pfm")
    assert rc == 0 and "EPE" not in stdout and not (tmp_path / "o2" / "Adirondack_error.png").exists()


def test_kitti_tree_calib_and_gt(tmp_path, capsys, model):
    root = tmp_path / "training"
    for fid, calib in (("000000", KITTI_CAM_TO_CAM), ("000001", KITTI_FRAME)):
        _img(root / "image_2" / f"{fid}_10.png")
        _img(root / "image_3" / f"{fid}_10.png", seed=1)
        sub = "calib_cam_to_cam" if fid == "000000" else "calib"
        (root / sub).mkdir(exist_ok=True)
        (root / sub / f"{fid}.txt").write_text(calib)
    (root / "disp_occ_0").mkdir()
    gt = np.zeros((20, 30), np.uint16)
    gt[:10] = 6 * 256  # upper half 6 px, lower half no GT
    cv2.imwrite(str(root / "disp_occ_0" / "000001_10.png"), gt)
    model.offset = 8.0
    out = tmp_path / "out"
    rc, stdout, err = _run(capsys, "infer", root, "--out", out, "--depth", "--format", "none", "--color", "none")
    assert rc == 0, err
    assert "000001_10: EPE 2.000 px, Bad-3 0.00 %" in stdout and "000000_10: EPE" not in stdout
    for fid in ("000000_10", "000001_10"):
        np.testing.assert_allclose(np.load(out / f"{fid}_depth.npy"), 721.5377 * KITTI_BASELINE / 8, rtol=1e-6)
    assert (out / "000001_10_error.png").exists() and not (out / "000000_10_error.png").exists()


def test_depth_without_calibration_stops_before_the_model(tmp_path, capsys, monkeypatch):
    loaded = []
    monkeypatch.setattr(ps_jax, "load_model", lambda **kw: loaded.append(1), raising=False)
    _img(tmp_path / "l.png")
    _img(tmp_path / "r.png", seed=1)
    rc, _, err = _run(capsys, "infer", tmp_path / "l.png", tmp_path / "r.png", "--out", tmp_path / "o", "--ply")
    assert rc == 2 and loaded == [] and "need a calibration" in err and str(tmp_path / "l.png") in err
    rc, _, err = _run(capsys, "infer", tmp_path / "l.png", tmp_path / "r.png", "--out", tmp_path / "o",
                      "--intrinsics", "100,100,15,10")
    assert rc == 2 and loaded == [] and "add --baseline" in err
    assert len(err.splitlines()) == 1 and not (tmp_path / "o").exists()


def test_gt_matched_by_name_not_order(tmp_path, capsys, model):
    for n in ("b", "c"):
        _img(tmp_path / "L" / f"{n}.png")
        _img(tmp_path / "R" / f"{n}.png", seed=1)
    for n, v in (("a", 0.0), ("b", 4.0), ("c", 7.0)):  # an extra file; sorted order would pair b with a
        fileio.write_pfm(tmp_path / "gt" / f"{n}.pfm", np.full((20, 30), v, np.float32))
    model.offset = 5.0
    rc, stdout, err = _run(capsys, "infer", tmp_path / "L", tmp_path / "R", "--gt", tmp_path / "gt",
                           "--out", tmp_path / "o", "--format", "none", "--color", "none")
    assert rc == 0, err
    assert "b: EPE 1.000 px" in stdout and "c: EPE 2.000 px" in stdout
    (tmp_path / "gt" / "c.pfm").rename(tmp_path / "gt" / "d.pfm")
    rc, _, err = _run(capsys, "infer", tmp_path / "L", tmp_path / "R", "--gt", tmp_path / "gt",
                      "--out", tmp_path / "o2")
    assert rc == 2 and "no ground-truth file named after the pair 'c'" in err


# ---------------------------------------------------------------- pictures


def test_color_range_options(tmp_path, capsys, model):
    model.offset, model.slope = 0.0, 1.0  # 0 .. 29 across
    _img(tmp_path / "l.png")
    _img(tmp_path / "r.png", seed=1)
    disp = np.broadcast_to(np.arange(30, dtype=np.float32), (20, 30))
    rc, _, err = _run(capsys, "infer", tmp_path / "l.png", tmp_path / "r.png", "--out", tmp_path / "a",
                      "--format", "none", "--vmin", 10, "--vmax", 20)
    assert rc == 0, err
    np.testing.assert_array_equal(fileio.read_image(tmp_path / "a" / "l_color.png"),
                                  fileio.colorize(disp, vmin=10, vmax=20))
    rc, _, _ = _run(capsys, "infer", tmp_path / "l.png", tmp_path / "r.png", "--out", tmp_path / "b",
                    "--format", "none")
    lo, hi = np.percentile(disp, [1, 99])
    np.testing.assert_array_equal(fileio.read_image(tmp_path / "b" / "l_color.png"), fileio.colorize(disp, vmin=lo, vmax=hi))
    assert (lo, hi) == colormap.color_range(disp)
    # one outlier does not set the range
    spiky = np.linspace(0, 10, 1000)
    spiky[3] = 1e4
    lo, hi = colormap.color_range(spiky)
    assert 0 < lo < 0.2 and 9.8 < hi < 10.0
    # with ground truth: its range over valid pixels
    g = np.full((20, 30), np.inf, np.float32)
    g[:, 5:15] = np.linspace(3, 12, 10)
    assert colormap.color_range(disp, gt=(g, np.isfinite(g))) == (3.0, 12.0)
    assert colormap.color_range(disp, vmax=7, gt=(g, np.isfinite(g))) == (3.0, 7.0)
    # colour bar: 64 px more, the picture itself unchanged
    rc, _, _ = _run(capsys, "infer", tmp_path / "l.png", tmp_path / "r.png", "--out", tmp_path / "c",
                    "--format", "none", "--colorbar", "--vmin", 0, "--vmax", 29)
    pic = fileio.read_image(tmp_path / "c" / "l_color.png")
    assert pic.shape == (20, 94, 3)
    np.testing.assert_array_equal(pic[:, :30], fileio.colorize(disp, vmin=0, vmax=29))


def test_side_by_side_and_log_error(tmp_path, capsys, model):
    model.offset = 5.0
    left = _img(tmp_path / "l.png")
    _img(tmp_path / "r.png", seed=1)
    g = np.full((20, 30), 5.0, np.float32)
    g[:, 10:] = 9.0  # error 4 px at gt 9: above 3 px and 5 % -> normalised min(4/3, 4/0.45) = 1.33
    fileio.write_pfm(tmp_path / "gt.pfm", g)
    out = tmp_path / "out"
    rc, _, err = _run(capsys, "infer", tmp_path / "l.png", tmp_path / "r.png", "--gt", tmp_path / "gt.pfm",
                      "--out", out, "--format", "none", "--side-by-side", "--log-error")
    assert rc == 0, err
    assert sorted(p.name for p in out.iterdir()) == ["l_color.png", "l_error.png", "l_error_log.png", "l_side.png"]
    log = fileio.read_image(out / "l_error_log.png")
    assert tuple(log[0, 0]) == colormap.KITTI_LOG_COLORS[0][2:] and tuple(log[0, 20]) == (254, 224, 144)
    side = fileio.read_image(out / "l_side.png")
    assert side.shape == (20, 3 * 30 + 2 * 4, 3)
    np.testing.assert_array_equal(side[:, :30], left)
    np.testing.assert_array_equal(side[:, 34:64], fileio.read_image(out / "l_color.png"))
    np.testing.assert_array_equal(side[:, 68:], log)
    assert (side[:, 30:34] == 255).all()


def test_kitti_log_colors_thresholds():
    gt = np.array([[50.0, 100.0, 50.0, 50.0, 10.0]])
    pred = gt + np.array([[0.0, 4.0, 4.0, 100.0, np.nan]])
    valid = np.array([[1, 1, 1, 1, 1]])
    img = colormap.kitti_error_map(pred, gt, valid)
    # 4 px at gt 100 is within 5 % (n = 0.8); at gt 50 it is a D1 outlier (n = 4/3)
    assert [tuple(x) for x in img[0]] == [(49, 54, 149), (224, 243, 248), (254, 224, 144), (165, 0, 38),
                                         (165, 0, 38)]
    assert (colormap.kitti_error_map(pred, gt, np.zeros_like(valid)) == 0).all()


# ---------------------------------------------------------------- --scale


def test_scale_runs_smaller_and_rescales_values(tmp_path, capsys, model):
    model.offset, model.slope = 4.0, 0.5
    _img(tmp_path / "l.png", 40, 64)
    _img(tmp_path / "r.png", 40, 64, seed=1)
    out = tmp_path / "out"
    rc, stdout, err = _run(capsys, "infer", tmp_path / "l.png", tmp_path / "r.png", "--out", out, "--format", "npy",
                           "--color", "none", "--scale", 0.5, "--no-retime")
    assert rc == 0, err
    assert model.shapes == [(20, 32, 3)]
    assert "running at 20 x 32 (--scale 0.5): memory estimate" in stdout
    d = np.load(out / "l.npy")
    assert d.shape == (40, 64)
    small = 4.0 + 0.5 * np.arange(32)
    want = cv2.resize(np.broadcast_to(small, (20, 32)).astype(np.float32), (64, 40),
                      interpolation=cv2.INTER_LINEAR) * 2
    np.testing.assert_allclose(d, want, rtol=1e-6)
    assert d.min() == pytest.approx(8.0) and d.max() == pytest.approx(2 * (4 + 0.5 * 31))
    rc, _, err = _run(capsys, "infer", tmp_path / "l.png", tmp_path / "r.png", "--out", out, "--scale", 2)
    assert rc == 2 and "--scale must be in (0, 1]" in err


# ---------------------------------------------------------------- eval: resolutions, D1, provenance


def _middeval3(root, res, scenes=("Piano", "Vintage"), h=20, w=30):
    for i, s in enumerate(scenes):
        d = root / "MiddEval3" / f"training{res}" / s
        _img(d / "im0.png", h, w, seed=i)
        _img(d / "im1.png", h, w, seed=i + 5)
        gt = np.full((h, w), 40.0, np.float32)
        gt[:, :10] = 100.0  # |10 - 100| = 90: > 3 px and > 5 %; |10 - 40| = 30 too; rows 0..4 exact
        gt[:5] = 10.0
        fileio.write_pfm(d / "disp0GT.pfm", gt)
        cv2.imwrite(str(d / "mask0nocc.png"), np.full((h, w), 255, np.uint8))


def test_eval_every_middlebury_resolution_d1_and_provenance(tmp_path, capsys, model):
    import hashlib
    import json

    model.offset = 10.0
    _middeval3(tmp_path, "Q")
    _middeval3(tmp_path, "F", scenes=("Piano",), h=40, w=60)
    ckpt = tmp_path / "weights.bin"
    ckpt.write_bytes(b"not really weights")
    out = tmp_path / "out"
    rc, stdout, err = _run(capsys, "eval", "--dataset", "MiddleburyQ", "--root", tmp_path, "--out", out,
                           "--checkpoint", ckpt)
    assert rc == 0, err
    bad = 100 * 15 / 20  # rows 5..19 of every column are wrong by 30 or 90 px
    assert f"| MiddleburyQ | noc | 2/2 | 0 | 0 | " in stdout and f"| 2 | {bad:.2f} |" in stdout
    summary = json.loads((out / "summary.json").read_text())
    r = summary["datasets"]["MiddleburyQ"]
    assert r["d1"] == pytest.approx(bad) and r["bad"] == pytest.approx(bad) and r["images"] == 2
    prov = summary["provenance"]
    assert prov["checkpoint_sha256"] == hashlib.sha256(b"not really weights").hexdigest()
    assert prov["versions"]["ps_jax"] == ps_jax.__version__ and prov["versions"]["jax"] and prov["versions"]["jaxlib"]
    assert prov["device"] and prov["config"] == {"max_disp": 192}
    rows = (out / "per_image.csv").read_text().splitlines()
    assert rows[0].endswith(",d1") and rows[1].endswith(f",{bad}")
    # --resolution picks the MiddEval3 folder; only Middlebury has it
    rc, stdout, err = _run(capsys, "eval", "--dataset", "Middlebury", "--resolution", "F", "--root", tmp_path)
    assert rc == 0, err
    assert "| MiddleburyF | noc | 1/1 |" in stdout and model.shapes[-1] == (40, 60, 3)
    rc, _, err = _run(capsys, "eval", "--dataset", "KITTI2015", "--resolution", "F", "--root", tmp_path)
    assert rc == 2 and "--resolution applies to the Middlebury" in err


def test_metrics_d1_beside_bad():
    from ps_jax import metrics

    gt = np.array([[10.0, 10.0, 100.0, 100.0, 50.0]])
    pred = gt + np.array([[3.5, 2.0, 4.0, 6.0, np.nan]])
    r = metrics.image_metrics(pred, gt, np.ones_like(gt), threshold=3.0)
    # Bad-3: 3.5, 4, 6, nan -> 80 %; D1 also needs > 5 % of gt: 3.5 (>0.5), 6 (>5), nan -> 60 %
    assert r.bad == pytest.approx(80.0) and r.d1 == pytest.approx(60.0)


def test_checkpoint_folder_hash(tmp_path):
    from ps_jax import provenance

    (tmp_path / "ck" / "sub").mkdir(parents=True)
    (tmp_path / "ck" / "a").write_bytes(b"1")
    (tmp_path / "ck" / "sub" / "b").write_bytes(b"2")
    h = provenance.checkpoint_sha256(tmp_path / "ck")
    assert len(h) == 64 and h == provenance.checkpoint_sha256(tmp_path / "ck")
    (tmp_path / "ck" / "sub" / "b").write_bytes(b"3")
    assert provenance.checkpoint_sha256(tmp_path / "ck") != h
    (tmp_path / "ck" / "sub" / "b").write_bytes(b"2")
    (tmp_path / "ck" / "sub" / "b").rename(tmp_path / "ck" / "sub" / "c")
    assert provenance.checkpoint_sha256(tmp_path / "ck") != h


# ---------------------------------------------------------------- command line


def test_version_help_texts_and_preset_choices(capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(["--version"])
    assert e.value.code == 0 and capsys.readouterr().out.strip() == f"ps-jax {ps_jax.__version__}"
    parser = cli.build_parser()
    subs = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    missing = []
    for name, sub in [("ps-jax", parser)] + list(subs.choices.items()):
        for a in sub._actions:
            if a.__class__.__name__ in ("_HelpAction", "_SubParsersAction"):
                continue
            if not a.help:
                missing.append(f"{name} {a.dest}")
    assert missing == []
    preset = next(a for a in subs.choices["infer"]._actions if a.dest == "preset")
    assert set(preset.choices) == set(ps_jax.PRESETS) and "tiny" in preset.choices
    rc, _, err = _run(capsys, "infer", "a", "b", "--preset", "huge")
    assert rc == 2 and "invalid choice: 'huge'" in err and "tiny" in err


def test_demo_runs_once_unless_timing_is_asked(tmp_path, capsys, model, monkeypatch):
    rng = np.random.default_rng(0)
    left = rng.integers(2, 256, (20, 30, 3), dtype=np.uint8)
    gt = np.full((20, 30), 5.0, np.float32)
    monkeypatch.setattr(cli.demo, "load_motorcycle", lambda: (left, left.copy(), gt))
    rc, stdout, err = _run(capsys, "demo", "--out", tmp_path / "d")
    assert rc == 0, err
    assert len(model.shapes) == 1
    assert "Motorcycle (Middlebury 2014, 20 x 30, from scikit-image)" in stdout
    assert "loading package default weights ..." in stdout and re.search(r"loaded in \d+\.\d s", stdout)
    assert "compiling for 32 x 32 (padded) ..." in stdout
    assert re.search(r"compiled and ran the first pair at 32 x 32 in \d+\.\d s", stdout)
    rc, stdout, _ = _run(capsys, "demo", "--out", tmp_path / "d2", "--time", "--side-by-side")
    assert rc == 0 and len(model.shapes) == 3
    assert re.search(r"time per pair, excluding compile: \d+\.\d+ s \(mean of 1", stdout)
    assert fileio.read_image(tmp_path / "d2" / "motorcycle_side.png").shape == (20, 98, 3)


def test_per_pair_lines_in_logs_and_eta_without_compile(tmp_path, capsys, model):
    for n in ("a", "b"):
        _img(tmp_path / "L" / f"{n}.png")
        _img(tmp_path / "R" / f"{n}.png", seed=1)
    rc, stdout, err = _run(capsys, "infer", tmp_path / "L", tmp_path / "R", "--out", tmp_path / "o",
                           "--format", "pfm", "--color", "none")
    assert rc == 0, err
    assert re.search(r"^infer 1/2 a \(\d+\.\d s elapsed\)$", stdout, re.M)
    assert re.search(r"^infer 2/2 b \(\d+\.\d s elapsed\)$", stdout, re.M)

    class Tty(stdio.StringIO):
        def isatty(self):
            return True

    s = Tty()
    bar = Progress(3, "x", stream=s, lines=False)
    bar.start -= 100.0  # 100 s so far, 98 of them compiling: 2 s for one step -> 4 s for the last two
    bar.update("p", exclude_s=98.0)
    eta = float(re.search(r"eta\s+(\d+)s", s.getvalue()).group(1))
    assert 3 <= eta <= 5
