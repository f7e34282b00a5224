"""Training readers on tiny trees in each dataset's real layout and file format."""

import json
import os

import cv2
import numpy as np
import pytest

from ps_jax import fileio
from ps_jax.datasets import DatasetError
from train.data import readers
from train.data.readers import FileDataset, build_mix

H, W = 6, 8


def _img(path, seed=0):
    os.makedirs(os.path.dirname(path), exist_ok=True)
    im = np.random.default_rng(seed).integers(0, 256, (H, W, 3), dtype=np.uint8)
    if path.endswith(".png"):
        fileio.write_png(path, im)
    else:
        cv2.imwrite(path, im[:, :, ::-1])
    return im


def _u16(path, a):
    os.makedirs(os.path.dirname(path), exist_ok=True)
    assert cv2.imwrite(path, a.astype(np.uint16))


def _pattern(lo, hi, seed):
    return np.random.default_rng(seed).integers(lo, hi, (H, W))


def test_sceneflow(tmp_path):
    root = str(tmp_path)
    lefts = ["frames_finalpass/TRAIN/A/0000/left/0006.png",  # Things
             "frames_finalpass/TRAIN/a_rain_of_stones_x2/left/0001.png",  # Monkaa
             "frames_finalpass/TRAIN/15mm_focallength/scene_forwards/fast/left/0001.png"]  # Driving
    gts = []
    for k, rel in enumerate(lefts):
        im = _img(os.path.join(root, rel), k)
        _img(os.path.join(root, rel.replace("left", "right")), k + 10)
        d = np.random.default_rng(k).uniform(-1, 50, (H, W)).astype(np.float32)
        fileio.write_pfm(os.path.join(root, rel.replace("frames_finalpass", "disparity").replace(".png", ".pfm")), d)
        gts.append((im, d))
    samples = readers.sceneflow(root)
    assert len(samples) == 3
    by_name = {os.path.relpath(s.left, root): s for s in samples}
    for k, rel in enumerate(lefts):
        s = by_name[rel]
        assert str(s.right).endswith(rel.replace("left", "right")) and not s.sparse
        assert s.dilate == ("mm_focallength" in rel)
        out = readers.load(s)
        np.testing.assert_array_equal(out["left"], gts[k][0])  # PNG is lossless: exact RGB
        np.testing.assert_array_equal(out["disp"], gts[k][1])
        np.testing.assert_array_equal(out["valid"], (gts[k][1] > 0).astype(np.float32))


def test_foundation_stereo(tmp_path):
    base = tmp_path / "part0" / "dataset" / "data"
    rgb = np.random.default_rng(1).integers(0, 256, (H, W, 3), dtype=np.uint8)
    rgb[0, 0] = 0
    _img(str(base / "left/rgb/000.jpg"))
    _img(str(base / "right/rgb/000.jpg"))
    os.makedirs(base / "left/disparity")
    fileio.write_png(str(base / "left/disparity/000.png"), rgb)  # RGB-encoded disparity
    (s,) = readers.foundation_stereo(str(tmp_path))
    out = readers.load(s)
    r, g, b = (rgb[..., i].astype(np.float64) for i in range(3))
    want = ((r * 65025 + g * 255 + b) / 1000).astype(np.float32)
    np.testing.assert_array_equal(out["disp"], want)
    np.testing.assert_array_equal(out["valid"], (want > 0).astype(np.float32))
    assert out["valid"][0, 0] == 0 and out["left"].shape == (H, W, 3)


def test_tartanair(tmp_path):
    seq = tmp_path / "abandonedfactory" / "abandonedfactory" / "Easy" / "P000"
    for i in range(2):
        _img(str(seq / f"image_left/00000{i}_left.png"), i)
        _img(str(seq / f"image_right/00000{i}_right.png"), i)
        os.makedirs(seq / "depth_left", exist_ok=True)
        np.save(seq / f"depth_left/00000{i}_left_depth.npy", np.full((H, W), 2.0 + i, np.float32))
    samples = readers.tartanair(str(tmp_path))
    assert len(samples) == 2
    for i, s in enumerate(samples):
        out = readers.load(s)
        np.testing.assert_array_equal(out["disp"], np.float32(80.0) / np.float32(2.0 + i))
        assert out["valid"].all()


def test_crestereo(tmp_path):
    raw = _pattern(0, 65535, 2)
    raw[1, 1] = 0
    _img(str(tmp_path / "tree/a_left.jpg"))
    _img(str(tmp_path / "tree/a_right.jpg"))
    _u16(str(tmp_path / "tree/a_left.disp.png"), raw)
    (s,) = readers.crestereo(str(tmp_path))
    out = readers.load(s)
    np.testing.assert_array_equal(out["disp"], raw.astype(np.float32) / 32)
    assert out["valid"][1, 1] == 0 and out["valid"].sum() == (raw > 0).sum()


def test_falling_things(tmp_path):
    folder = tmp_path / "mixed" / "kitchen_0"
    depth = _pattern(1, 20000, 3)
    depth[0, 0] = 0
    _img(str(folder / "000000.left.jpg"))
    _img(str(folder / "000000.right.jpg"))
    _u16(str(folder / "000000.left.depth.png"), depth)
    fx = 768.1605834960938
    with open(folder / "_camera_settings.json", "w") as f:
        json.dump({"camera_settings": [{"intrinsic_settings": {"fx": fx, "fy": fx}}]}, f)
    (s,) = readers.falling_things(str(tmp_path))
    out = readers.load(s)
    with np.errstate(divide="ignore"):
        want = np.float32(fx * 600.0) / depth.astype(np.float32)
    np.testing.assert_array_equal(out["disp"], want)
    # zero depth -> +inf, still "valid" as upstream; the max-disparity test drops it later
    assert np.isinf(out["disp"][0, 0]) and out["valid"].all()


def test_vkitti2(tmp_path):
    frames = tmp_path / "Scene01" / "15-deg-left" / "frames"
    depth = _pattern(100, 20000, 4)
    depth[2, 3] = 65535  # sky
    depth[0, 0] = 500
    for cam in (0, 1):
        _img(str(frames / f"rgb/Camera_{cam}/rgb_00000.jpg"), cam)
    _u16(str(frames / "depth/Camera_0/depth_00000.png"), depth)
    (s,) = readers.vkitti2(str(tmp_path))
    assert "Camera_1" in str(s.right)
    out = readers.load(s)
    want = np.float32(725.0087 * 0.532725 * 100) / depth.astype(np.float32)
    want[2, 3] = 0
    np.testing.assert_array_equal(out["disp"], want)
    assert out["valid"][2, 3] == 0 and out["valid"].sum() == H * W - 1
    # the point at 5 m (500 cm): fx * B / Z = 725.0087 * 0.532725 / 5
    np.testing.assert_allclose(out["disp"][0, 0], 77.246052, rtol=1e-6)


@pytest.mark.parametrize("year", ["2012", "2015", "all"])
def test_kitti(tmp_path, year):
    dirs = {"2012": ("colored_0", "colored_1", "disp_occ"), "2015": ("image_2", "image_3", "disp_occ_0")}
    raws = {}
    for y, (l, r, d) in dirs.items():
        base = tmp_path / y / "training"
        _img(str(base / l / "000000_10.png"))
        _img(str(base / r / "000000_10.png"))
        _img(str(base / l / "000000_11.png"))  # the second frame of a pair is not used
        raws[y] = _pattern(0, 3, 5) * 1000 + 7
        raws[y][0] = 0
        _u16(str(base / d / "000000_10.png"), raws[y])
    samples = readers.kitti(str(tmp_path), year)
    assert len(samples) == (2 if year == "all" else 1) and all(s.sparse for s in samples)
    out = readers.load(samples[-1])
    raw = raws["2012" if year == "2012" else "2015"]
    np.testing.assert_array_equal(out["disp"], raw.astype(np.float32) / 256)
    np.testing.assert_array_equal(out["valid"], (raw > 0).astype(np.float32))


def test_mix_weights_and_errors(tmp_path):
    roots = {}
    for name in ("crestereo", "tartanair"):
        roots[name] = str(tmp_path / name)
    _img(os.path.join(roots["crestereo"], "hole/a_left.jpg"))
    _img(os.path.join(roots["crestereo"], "hole/a_right.jpg"))
    _u16(os.path.join(roots["crestereo"], "hole/a_left.disp.png"), _pattern(1, 99, 0))
    mix = build_mix([("crestereo", 2)], roots)
    assert len(mix) == 2 and mix[0] == mix[1]
    assert len(FileDataset(mix)) == 2 and FileDataset(mix)[1]["disp"].shape == (H, W)
    with pytest.raises(DatasetError, match="tartanair.*tartanair"):
        build_mix([("tartanair", 1)], roots)  # root folder does not exist
    with pytest.raises(DatasetError, match="foundation_stereo"):
        build_mix("unlimited", roots)  # first dataset of the mix has no root
    with pytest.raises(KeyError):
        build_mix([("nope", 1)], roots)
    assert [n for n, _ in readers.MIXES["unlimited"]] == [
        "foundation_stereo", "tartanair", "crestereo", "falling_things", "sceneflow"]
    assert [w for _, w in readers.MIXES["unlimited"]] == [1, 1, 2, 3, 5]
