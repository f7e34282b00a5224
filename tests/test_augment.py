"""Augmentor properties: geometry, disparity scaling, masks, jitter, erase, determinism."""

import numpy as np
import pytest

from train.data import jitter
from train.data.augment import Augmentor, dilate_disparity, resize_sparse

CROP = (32, 64)


def ramp_sample(h=48, w=96, disp=5.0, sparse=False):
    """Left/right hold x in channel 0 and y in channel 1, so crops reveal the geometry."""
    yy, xx = np.mgrid[0:h, 0:w]
    im = np.stack([xx, yy, (xx + yy) % 7], -1).astype(np.uint8)
    valid = np.ones((h, w), np.float32)
    if sparse:
        valid[:] = 0
        valid[::3, ::3] = 1
    valid[:, : w // 2] = 0  # left half has no ground truth
    return {"left": im, "right": im.copy(), "disp": np.full((h, w), disp, np.float32) * valid,
            "valid": valid, "sparse": sparse, "dilate": False}


def plain(**kw):
    return Augmentor(crop=CROP, color=False, erase_prob=0.0, **kw)


def slope(a, axis):
    return float(np.median(np.diff(a, axis=axis)))


@pytest.mark.parametrize("seed", range(6))
def test_dense_scale_disp_and_valid(seed):
    out = plain()(ramp_sample(), np.random.default_rng(seed))
    assert out["left"].shape == CROP + (3,) and out["disp"].shape == CROP and out["valid"].shape == CROP
    sx = 1.0 / slope(out["left"][..., 0], 1)  # output x-step in source pixels is 1/sx
    sy = 1.0 / slope(out["left"][..., 1], 0)
    assert 2 ** -0.4 - 1e-3 <= sx <= 2 ** 0.6 + 1e-3 and 2 ** -0.4 - 1e-3 <= sy <= 2 ** 0.6 + 1e-3
    assert sx >= 65 / 96 - 1e-3 and sy >= 33 / 48 - 1e-3  # clipped at (crop + 1) / size
    src_x = out["left"][..., 0]
    inside = src_x >= 48.6  # well inside the half with ground truth
    np.testing.assert_allclose(out["disp"][inside], 5.0 * sx, rtol=2e-3)
    assert (out["valid"][inside] == 1).all() and (out["valid"][src_x <= 46.4] == 0).all()


@pytest.mark.parametrize("seed", range(6))
def test_sparse_scatter(seed):
    out = plain()(ramp_sample(sparse=True), np.random.default_rng(seed))
    assert out["disp"].shape == CROP
    sx = 1.0 / slope(out["left"][..., 0], 1)
    v = out["valid"] == 1
    assert v.any() and set(np.unique(out["valid"])) <= {0.0, 1.0}
    np.testing.assert_allclose(out["disp"][v], 5.0 * sx, rtol=2e-3)  # value d * sx at each kept point
    assert (out["disp"][~v] == 0).all()
    assert abs(1.0 / slope(out["left"][..., 1], 0) - sx) < 2e-3  # no stretch for sparse data


def test_resize_sparse_points():
    disp = np.zeros((10, 10), np.float32)
    valid = np.zeros_like(disp)
    for (y, x, d) in [(0, 4, 1.0), (3, 3, 2.0), (9, 9, 3.0), (5, 0, 4.0)]:
        disp[y, x], valid[y, x] = d, 1
    d2, v2 = resize_sparse(disp, valid, 1.5, 0.5)
    assert d2.shape == (5, 15)
    # (3,3) -> (round 1.5, round 4.5) = (2, 4); numpy rounds half to even
    assert v2[2, 4] == 1 and d2[2, 4] == np.float32(2.0 * 1.5)
    assert v2[4, 14] == 1 and d2[4, 14] == np.float32(4.5)  # (9,9) -> (4.5->4, 13.5->14)
    assert v2.sum() == 2  # row 0 and column 0 are dropped


def test_y_jitter_bounds():
    offsets = []
    for seed in range(40):
        out = plain(min_scale=0.0, max_scale=0.0, stretch_prob=0.0)(ramp_sample(), np.random.default_rng(seed))
        dy = out["right"][..., 1] - out["left"][..., 1]  # same image: row offset of the right crop
        assert np.ptp(dy) == 0
        offsets.append(int(dy[0, 0] * 1.0 / slope(out["left"][..., 1], 0)))
    assert max(map(abs, offsets)) <= 2 and len(set(offsets)) > 1
    for seed in range(10):
        out = plain()(ramp_sample(sparse=True), np.random.default_rng(seed))
        np.testing.assert_array_equal(out["right"], out["left"])  # sparse: no vertical jitter


def test_determinism():
    rng = np.random.default_rng(0)
    s = {"left": rng.integers(0, 256, (60, 100, 3), dtype=np.uint8),
         "right": rng.integers(0, 256, (60, 100, 3), dtype=np.uint8),
         "disp": rng.uniform(0, 20, (60, 100)).astype(np.float32),
         "valid": np.ones((60, 100), np.float32), "sparse": False, "dilate": False}
    aug = Augmentor(crop=CROP)
    a = aug(s, np.random.default_rng([1, 2, 3]))
    b = aug(s, np.random.default_rng([1, 2, 3]))
    c = aug(s, np.random.default_rng([1, 2, 4]))
    assert all(np.array_equal(a[k], b[k]) for k in a)
    assert not np.array_equal(a["left"], c["left"])
    for k in ("left", "right"):
        assert a[k].dtype == np.float32 and a[k].min() >= 0 and a[k].max() <= 255


def test_color_jitter_range_and_shared_params():
    rng = np.random.default_rng(3)
    im = rng.integers(0, 256, (20, 30, 3), dtype=np.uint8)
    for seed in range(20):
        p = jitter.jitter_params(np.random.default_rng(seed))
        out = jitter.color_jitter(im, p)
        assert out.dtype == np.uint8 and out.shape == im.shape
    # symmetric case: one draw for the stacked pair, so identical inputs stay identical
    aug = Augmentor(crop=(16, 16), asymmetric_prob=0.0, erase_prob=0.0)
    left, right = aug._jitter(np.random.default_rng(5), im, im)
    np.testing.assert_array_equal(left, right)
    aug = Augmentor(crop=(16, 16), asymmetric_prob=1.0, erase_prob=0.0)
    left, right = aug._jitter(np.random.default_rng(5), im, im)
    assert not np.array_equal(left, right)


def test_color_jitter_matches_pil():
    """The ops in the drawn order, each as torchvision applies it to a PIL image."""
    from PIL import Image, ImageEnhance

    im = np.random.default_rng(4).integers(0, 256, (64, 64, 3), dtype=np.uint8)
    b, c, s, h = 1.31, 0.67, 0.23, -0.121

    def pil_hue(a, f):
        hh, ss, vv = Image.fromarray(a).convert("HSV").split()
        nh = np.array(hh, np.uint8) + np.uint8(np.int16(f * 255).astype(np.uint8))
        return np.array(Image.merge("HSV", (Image.fromarray(nh.astype(np.uint8), "L"), ss, vv)).convert("RGB"))

    ref = {0: lambda a: np.array(ImageEnhance.Brightness(Image.fromarray(a)).enhance(b)),
           1: lambda a: np.array(ImageEnhance.Contrast(Image.fromarray(a)).enhance(c)),
           2: lambda a: np.array(ImageEnhance.Color(Image.fromarray(a)).enhance(s)),
           3: lambda a: pil_hue(a, h)}
    for order in ([0, 1, 2, 3], [3, 2, 1, 0], [1, 3, 0, 2]):
        want = im
        for k in order:
            want = ref[k](want)
        np.testing.assert_array_equal(jitter.color_jitter(im, (np.array(order), b, c, s, h)), want)


def test_erase_touches_only_right():
    rng = np.random.default_rng(7)
    s = {"left": rng.integers(0, 256, (101, 201, 3), dtype=np.uint8),
         "right": rng.integers(0, 256, (101, 201, 3), dtype=np.uint8),
         "disp": np.ones((101, 201), np.float32), "valid": np.ones((101, 201), np.float32),
         "sparse": False, "dilate": False}
    mean = s["right"].reshape(-1, 3).mean(0)
    aug = Augmentor(crop=(100, 200), color=False, erase_prob=1.0, min_scale=0.0, max_scale=0.0,
                    stretch_prob=0.0)  # scale exactly 1: the crop is a plain window
    changed_any = False
    for seed in range(8):
        out = aug(s, np.random.default_rng(seed))
        # locate the crop window by matching the untouched left image
        hits = [(y, x) for y in range(2) for x in range(2)
                if np.array_equal(s["left"][y:y + 100, x:x + 200].astype(np.float32), out["left"])]
        assert hits, "left image must be an untouched crop"
        y, x = hits[0]
        src = s["right"][y:y + 100, x:x + 200].astype(np.float32)
        diff = np.any(out["right"] != src, axis=-1)
        np.testing.assert_allclose(out["right"][diff], np.broadcast_to(mean, out["right"][diff].shape), rtol=1e-5)
        if diff.any():
            changed_any = True
            ys, xs = np.nonzero(diff)
            assert np.ptp(ys) < 2 * 99 and np.ptp(xs) < 2 * 99
    assert changed_any


def test_driving_dilation():
    d = np.zeros((5, 5), np.float32)
    d[2, 2] = 3.0
    out = dilate_disparity(d)
    cross = np.zeros((5, 5), np.float32)
    cross[1:4, 2] = cross[2, 1:4] = 3.0
    np.testing.assert_array_equal(out, cross)
    # in the pipeline the flag widens the disparity edge and leaves the images alone
    s = ramp_sample()
    a = plain()(s, np.random.default_rng(0))
    b = plain()(dict(s, dilate=True), np.random.default_rng(0))
    np.testing.assert_array_equal(a["left"], b["left"])
    assert (b["disp"] >= a["disp"]).all() and (b["disp"] > a["disp"]).any()


def test_training_config_sets_the_scale_range():
    """train.py's aug_scale reaches the augmentor: a range fixed at log2 1.25 scales
    every dense sample's disparity by 1.25 (stretch off), the default is the original's."""
    import dataclasses

    from train.configs.base import TrainConfig
    from train.train import build_loader

    tc = dataclasses.replace(TrainConfig(), data="synthetic", synth_size=(64, 128), crop=(48, 96), batch=2,
                             workers=0, aug_scale=(np.log2(1.25), np.log2(1.25)))
    aug = build_loader(tc, 0).builder.transform
    assert (aug.min_scale, aug.max_scale) == pytest.approx((np.log2(1.25),) * 2)
    assert (Augmentor().min_scale, Augmentor().max_scale) == (TrainConfig().aug_scale[0], TrainConfig().aug_scale[1])
    aug.stretch_prob = 0.0
    h, w = 64, 128
    sample = {"left": np.full((h, w, 3), 100, np.uint8), "right": np.full((h, w, 3), 100, np.uint8),
              "disp": np.full((h, w), 8.0, np.float32), "valid": np.ones((h, w), np.float32),
              "sparse": False, "dilate": False}
    out = aug(sample, np.random.default_rng(0))
    assert out["disp"].shape == (48, 96)
    np.testing.assert_allclose(out["disp"], 8.0 * 1.25, rtol=1e-5)
