"""Evaluation loaders on tiny synthetic trees in the real benchmark file formats."""

import cv2
import numpy as np
import pytest

from ps_jax import datasets as D
from ps_jax import protocol
from ps_jax import fileio

H, W = 6, 8


def _rgb(seed, h=H, w=W):
    return np.random.default_rng(seed).integers(0, 256, (h, w, 3), dtype=np.uint8)


def _png(path, rgb):
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), rgb[..., ::-1])
    return rgb


def _gray_png(path, a):
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), a)


def _sparse_u16(seed, h=H, w=W):
    raw = np.random.default_rng(seed).integers(1, 60000, (h, w)).astype(np.uint16)
    raw[::2, ::3] = 0  # holes without GT
    return raw


def _mask(seed, h=H, w=W):
    return np.random.default_rng(seed).choice(np.array([0, 128, 255], np.uint8), (h, w))


def _pfm_gt(seed, h=H, w=W):
    d = (np.random.default_rng(seed).random((h, w)) * 50).astype(np.float32)
    d[0, 0] = np.inf  # Middlebury "unknown"
    return d


# ---------------------------------------------------------------- KITTI


@pytest.mark.parametrize("year, cams, occ, noc", [
    ("2015", ("image_2", "image_3"), "disp_occ_0", "disp_noc_0"),
    ("2012", ("colored_0", "colored_1"), "disp_occ", "disp_noc"),
])
def test_kitti(tmp_path, year, cams, occ, noc):
    base = tmp_path / year / "training"
    want = {}
    for i, fid in enumerate(["000001", "000000"]):
        left = _png(base / cams[0] / f"{fid}_10.png", _rgb(i))
        right = _png(base / cams[1] / f"{fid}_10.png", _rgb(10 + i))
        _png(base / cams[0] / f"{fid}_11.png", _rgb(20 + i))  # later frame: not part of the set
        raw_occ, raw_noc = _sparse_u16(i), _sparse_u16(i)
        raw_noc[1] = 0  # noc has fewer pixels
        _gray_png(base / occ / f"{fid}_10.png", raw_occ)
        _gray_png(base / noc / f"{fid}_10.png", raw_noc)
        want[fid] = (left, right, raw_occ, raw_noc)
    for mask in ("all", "noc"):
        ds = D.kitti(tmp_path, year=year, mask=mask)
        assert len(ds) == 2
        samples = list(ds)
        assert [s.name for s in samples] == ["000000", "000001"]  # sorted
        for s in samples:
            left, right, raw_occ, raw_noc = want[s.name]
            raw = raw_occ if mask == "all" else raw_noc
            np.testing.assert_array_equal(s.left, left)
            np.testing.assert_array_equal(s.right, right)
            assert s.disp.dtype == np.float32 and s.valid.dtype == np.float32
            np.testing.assert_array_equal(s.disp, raw.astype(np.float32) / 256)
            np.testing.assert_array_equal(s.valid, (raw > 0).astype(np.float32))
    assert D.kitti(tmp_path, year=year, mask="noc")[0].valid.sum() < D.kitti(tmp_path, year=year)[0].valid.sum()


def test_kitti_testing_split_has_no_gt(tmp_path):
    base = tmp_path / "2015" / "testing"
    _png(base / "image_2" / "000000_10.png", _rgb(0))
    _png(base / "image_3" / "000000_10.png", _rgb(1))
    s = D.kitti(tmp_path, year="2015", split="testing")[0]
    assert s.name == "000000" and s.disp is None and s.valid is None and s.left.shape == (H, W, 3)


def test_kitti_count_mismatch_and_bad_mask(tmp_path):
    base = tmp_path / "2015" / "training"
    for fid in ("000000", "000001"):
        _png(base / "image_2" / f"{fid}_10.png", _rgb(0))
        _gray_png(base / "disp_occ_0" / f"{fid}_10.png", _sparse_u16(0))
    _png(base / "image_3" / "000000_10.png", _rgb(1))
    with pytest.raises(D.DatasetError, match=r"file counts do not match \(left: 2, right: 1, disparity: 2\)"):
        D.kitti(tmp_path, year="2015")
    with pytest.raises(ValueError, match="mask must be"):
        D.kitti(tmp_path, mask="occ")


def test_pairing_mismatch_is_reported(tmp_path):
    base = tmp_path / "2015" / "training"
    _png(base / "image_2" / "000000_10.png", _rgb(0))
    _png(base / "image_3" / "000005_10.png", _rgb(1))
    _gray_png(base / "disp_occ_0" / "000000_10.png", _sparse_u16(0))
    with pytest.raises(D.DatasetError, match="do not pair up"):
        D.kitti(tmp_path)


# ---------------------------------------------------------------- Middlebury / ETH3D


def _mb_scene(folder, seed, gray=False):
    if gray:
        g0 = np.random.default_rng(seed).integers(0, 256, (H, W), dtype=np.uint8)
        _gray_png(folder / "im0.png", g0)
        _gray_png(folder / "im1.png", g0[:, ::-1].copy())
        left = np.repeat(g0[..., None], 3, axis=2)
    else:
        left = _png(folder / "im0.png", _rgb(seed))
        _png(folder / "im1.png", _rgb(seed + 100))
    gt, m = _pfm_gt(seed), _mask(seed)
    return left, gt, m


def _write_gt(folder, gt_name, gt, m):
    folder.mkdir(parents=True, exist_ok=True)
    fileio.write_pfm(folder / gt_name, gt)
    _gray_png(folder / "mask0nocc.png", m)


def _check_mb(ds, want):
    assert [s.name for s in ds] == sorted(want)
    for s in ds:
        left, gt, m = want[s.name]
        np.testing.assert_array_equal(s.left, left)
        np.testing.assert_array_equal(s.disp, gt)  # +inf kept in disp ...
        assert s.valid[0, 0] == 0  # ... but never valid


@pytest.mark.parametrize("mask", ["noc", "all"])
def test_middeval3(tmp_path, mask):
    want = {}
    for i, scene in enumerate(["Piano", "Adirondack"]):
        folder = tmp_path / "MiddEval3" / "trainingH" / scene
        left, gt, m = _mb_scene(folder, i)
        _write_gt(folder, "disp0GT.pfm", gt, m)
        want[scene] = (left, gt, m)
    # another resolution must not leak in
    _mb_scene(tmp_path / "MiddEval3" / "trainingF" / "Other", 9)
    ds = D.middlebury(tmp_path, resolution="H", mask=mask)
    assert len(ds) == 2
    _check_mb(ds, want)
    for s in ds:
        _, gt, m = want[s.name]
        keep = (m == 255) if mask == "noc" else (m > 0)
        np.testing.assert_array_equal(s.valid, (keep & np.isfinite(gt)).astype(np.float32))


def test_middeval3_test_split_and_missing_mask(tmp_path):
    folder = tmp_path / "MiddEval3" / "testH" / "Australia"
    _mb_scene(folder, 0)
    s = D.middlebury(tmp_path, split="test")[0]
    assert s.name == "Australia" and s.disp is None
    folder = tmp_path / "MiddEval3" / "trainingQ" / "Motorcycle"
    _mb_scene(folder, 1)
    fileio.write_pfm(folder / "disp0GT.pfm", _pfm_gt(1))
    ds = D.middlebury(tmp_path, resolution="Q")
    with pytest.raises(D.DatasetError, match="mask0nocc.png is missing") as e:
        ds[0]
    assert e.value.path == str(folder / "mask0nocc.png")


def test_middlebury2021(tmp_path):
    want = {}
    for i, scene in enumerate(["artroom1", "chess2"]):
        folder = tmp_path / "2021" / "data" / scene
        left, gt, m = _mb_scene(folder, i)
        _write_gt(folder, "disp0.pfm", gt, m)
        want[scene] = (left, gt, m)
    ds = protocol.build("Middlebury2021", tmp_path)
    assert ds.name == "Middlebury2021"
    _check_mb(ds, want)
    for s in ds:
        _, gt, m = want[s.name]
        np.testing.assert_array_equal(s.valid, ((m == 255) & np.isfinite(gt)).astype(np.float32))


@pytest.mark.parametrize("mask", ["noc", "all"])
def test_eth3d_gray_images_and_separate_gt(tmp_path, mask):
    want = {}
    for i, scene in enumerate(["delivery_area_1l", "electro_1s"]):
        left, gt, m = _mb_scene(tmp_path / "two_view_training" / scene, i, gray=True)
        _write_gt(tmp_path / "two_view_training_gt" / scene, "disp0GT.pfm", gt, m)
        want[scene] = (left, gt, m)
    ds = D.eth3d(tmp_path, mask=mask)
    _check_mb(ds, want)
    for s in ds:
        _, gt, m = want[s.name]
        assert s.left.shape == (H, W, 3) and (s.left[..., 0] == s.left[..., 2]).all()
        keep = (m == 255) if mask == "noc" else (m > 0)
        np.testing.assert_array_equal(s.valid, (keep & np.isfinite(gt)).astype(np.float32))


# ---------------------------------------------------------------- DrivingStereo / Booster


@pytest.mark.parametrize("resolution, size, scale", [("H", "half", 256.0), ("F", "full", 128.0)])
def test_driving_stereo_divisor_from_argument(tmp_path, resolution, size, scale):
    # the root's name holds the *other* size word: the divisor must not come from the path
    root = tmp_path / ("full_data" if size == "half" else "half_data")
    want = {}
    for i, stem in enumerate(["2018-10-19-09-30-39_2018-10-19-09-31-14-519", "2018-10-19-09-30-39_2018-10-19-09-31-14-619"]):
        left = _rgb(i)
        cv2.imwrite(str(_mk(root / "foggy" / f"left-image-{size}-size" / f"{stem}.jpg")), left[..., ::-1])
        cv2.imwrite(str(_mk(root / "foggy" / f"right-image-{size}-size" / f"{stem}.jpg")), _rgb(5)[..., ::-1])
        raw = _sparse_u16(i)
        _gray_png(root / "foggy" / f"disparity-map-{size}-size" / f"{stem}.png", raw)
        want[stem] = raw
    ds = D.driving_stereo(root, weather="foggy", resolution=resolution)
    assert len(ds) == 2
    for s in ds:
        assert s.left.shape == (H, W, 3)  # JPEG decodes to RGB of the right size
        np.testing.assert_array_equal(s.disp, want[s.name].astype(np.float32) / scale)
        np.testing.assert_array_equal(s.valid, (want[s.name] > 0).astype(np.float32))
    other = "F" if resolution == "H" else "H"
    with pytest.raises(D.DatasetError, match="no files match"):
        D.driving_stereo(root, weather="foggy", resolution=other)


def _mk(path):
    path.parent.mkdir(parents=True, exist_ok=True)
    return path


def test_booster_images_share_scene_gt(tmp_path):
    want = {}
    for j, scene in enumerate(["Bathroom", "Bedroom"]):
        folder = tmp_path / "train" / "balanced" / scene
        for k in range(3):
            _png(folder / "camera_00" / f"im{k}.png", _rgb(10 * j + k))
            _png(folder / "camera_02" / f"im{k}.png", _rgb(50 + 10 * j + k))
        disp = (np.random.default_rng(j).random((H, W)) * 80).astype(np.float32)
        disp[2, 2] = np.inf  # a masked-in non-finite value stays valid per the mask
        np.save(folder / "disp_00.npy", disp)
        m = np.zeros((H, W), np.uint8)
        m[:3] = 255
        m[2, 2] = 1
        _gray_png(folder / "mask_00.png", m)
        want[scene] = (disp, m)
    ds = protocol.build("BoosterQ", tmp_path)
    assert len(ds) == 6
    names = [s.name for s in ds]
    assert names == [f"{sc}/im{k}" for sc in ("Bathroom", "Bedroom") for k in range(3)]
    for s in ds:
        disp, m = want[s.name.split("/")[0]]
        np.testing.assert_array_equal(s.disp, disp)
        np.testing.assert_array_equal(s.valid, (m > 0).astype(np.float32))
    assert ds[3].valid.sum() == 3 * W


def test_booster_missing_gt(tmp_path):
    folder = tmp_path / "train" / "balanced" / "Kitchen"
    _png(folder / "camera_00" / "im0.png", _rgb(0))
    _png(folder / "camera_02" / "im0.png", _rgb(1))
    with pytest.raises(D.DatasetError, match="no disp_00.npy"):
        D.booster(tmp_path)


# ---------------------------------------------------------------- errors, registry


def test_missing_and_empty_roots_name_root_and_glob(tmp_path):
    with pytest.raises(D.DatasetError, match="does not exist") as e:
        D.eth3d(tmp_path / "nope")
    assert e.value.path == str(tmp_path / "nope") and "two_view_training/*/im0.png" in str(e.value)
    with pytest.raises(D.DatasetError, match=r"no files match 2015/training/image_2/\*_10.png") as e:
        D.kitti(tmp_path)
    assert e.value.path == str(tmp_path)


def test_size_mismatches(tmp_path):
    base = tmp_path / "2015" / "training"
    _png(base / "image_2" / "000000_10.png", _rgb(0))
    _png(base / "image_3" / "000000_10.png", _rgb(1, w=W + 2))
    _gray_png(base / "disp_occ_0" / "000000_10.png", _sparse_u16(0))
    with pytest.raises(D.DatasetError, match="differ in size"):
        D.kitti(tmp_path)[0]
    _png(base / "image_3" / "000000_10.png", _rgb(1))
    _gray_png(base / "disp_occ_0" / "000000_10.png", _sparse_u16(0, h=H + 1))
    with pytest.raises(D.DatasetError, match=f"ground truth is {W}x{H + 1} but the image is {W}x{H}"):
        D.kitti(tmp_path)[0]


def test_ground_truth_formats_are_checked(tmp_path):
    # KITTI GT stored as 8-bit (values / 256 would be scored as disparities below 1 px)
    base = tmp_path / "k" / "2015" / "training"
    _png(base / "image_2" / "000000_10.png", _rgb(0))
    _png(base / "image_3" / "000000_10.png", _rgb(1))
    _gray_png(base / "disp_occ_0" / "000000_10.png", (_sparse_u16(0) // 256).astype(np.uint8))
    with pytest.raises(fileio.ImageReadError, match="an 8-bit PNG is not a disparity map") as e:
        D.kitti(tmp_path / "k")[0]
    assert e.value.path == str(base / "disp_occ_0" / "000000_10.png")
    # a 16-bit Middlebury mask: its 255/128/0 codes would mark nothing non-occluded
    folder = tmp_path / "m" / "MiddEval3" / "trainingH" / "Piano"
    _, gt, m = _mb_scene(folder, 0)
    _write_gt(folder, "disp0GT.pfm", gt, m.astype(np.uint16) * 257)
    with pytest.raises(D.DatasetError, match="expected an 8-bit mask") as e:
        D.middlebury(tmp_path / "m")[0]
    assert e.value.path == str(folder / "mask0nocc.png")


def test_dataset_pixel_cap(tmp_path):
    base = tmp_path / "2015" / "testing"
    _png(base / "image_2" / "000000_10.png", _rgb(0))
    _png(base / "image_3" / "000000_10.png", _rgb(1))
    ds = D.kitti(tmp_path, split="testing")
    assert ds[0].left.shape == (H, W, 3)
    ds.max_pixels = H * W - 1
    with pytest.raises(fileio.ImageReadError, match=f"image is {W}x{H}"):
        ds[0]
