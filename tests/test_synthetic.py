"""Procedural stereo: the right view warped by the GT disparity gives back the left."""

import dataclasses

import cv2
import numpy as np

from train.data.synthetic import SyntheticStereo, render_scene


def warp_right(right, disp):
    """Sample right at (x - d, y) with bilinear interpolation; float32 [H, W, 3]."""
    h, w = disp.shape
    xs = np.arange(w, dtype=np.float32)[None, :] - disp
    ys = np.broadcast_to(np.arange(h, dtype=np.float32)[:, None], (h, w))
    return cv2.remap(right.astype(np.float32), xs, np.ascontiguousarray(ys), cv2.INTER_LINEAR)

def assert_views_match(ds, lo, hi):
    """Every pair of ``ds``: disparities within [lo, hi], and the right view warped by
    them gives back the left one on the valid pixels (median error < 2 grey levels)."""
    for i in range(len(ds)):
        s = ds[i]
        assert s["disp"].min() >= lo - 1e-4 and s["disp"].max() <= hi + 1e-4
        v = s["valid"] > 0
        err = np.abs(warp_right(s["right"], s["disp"]) - s["left"].astype(np.float32)).mean(-1)
        assert np.median(err[v]) < 2.0, np.median(err[v])



def test_warp_reproduces_left():
    ds = SyntheticStereo(96, 192, max_disp=32, length=10, seed=1, noise=0.0, gain=0.0)
    for i in range(4):
        s = ds[i]
        left = s["left"].astype(np.float32)
        v = s["valid"] > 0
        err = np.abs(warp_right(s["right"], s["disp"]) - left).mean(-1)
        # residue: sub-pixel texture interpolation and pixels next to an edge in the right view
        assert np.median(err[v]) < 2.0, np.median(err[v])
        assert np.mean(err[v] < 8) > 0.75  # fine stripes lose contrast under bilinear sampling
        # without the shift the views do not match
        assert np.median(np.abs(s["right"].astype(np.float32) - left).mean(-1)[v]) > 3 * np.median(err[v])


def test_ranges_masks_and_determinism():
    ds = SyntheticStereo(64, 128, min_disp=2, max_disp=24, length=5, seed=3)
    a, b = ds[2], ds[2]
    assert all(np.array_equal(a[k], b[k]) for k in ("left", "right", "disp", "valid"))
    assert not np.array_equal(ds[3]["left"], a["left"])
    assert not np.array_equal(SyntheticStereo(64, 128, 2, 24, length=5, seed=4)[2]["left"], a["left"])
    for i in range(5):
        s = ds[i]
        assert s["left"].shape == (64, 128, 3) and s["left"].dtype == np.uint8
        assert s["disp"].min() >= 2 - 1e-4 and s["disp"].max() <= 24 + 1e-4
        inv = s["valid"] == 0
        assert inv.any() and (s["valid"] == 1).mean() > 0.5
        # columns whose match falls left of the right image are always invalid
        x = np.arange(128)[None, :]
        assert inv[x - s["disp"] < 0].all()


def test_exact_match_and_occlusions_at_integer_disparities():
    # frontal planes at whole disparities: no interpolation, so visible points match bit for bit
    hidden = 0
    for seed in range(6):
        s = render_scene(np.random.default_rng(seed), 80, 160, 0, 32, noise=0.0, gain=0.0, integer=True)
        d = s["disp"].astype(np.int64)
        assert (s["disp"] == d).all()
        yy, xx = np.mgrid[0:80, 0:160]
        xr = xx - d
        v = s["valid"] > 0
        np.testing.assert_array_equal(s["right"][yy[v], xr[v]], s["left"][v])
        # invalid pixels whose match is inside the frame see another surface there
        occ = ~v & (xr >= 0)
        same = np.all(s["right"][yy[occ], xr[occ]] == s["left"][occ], axis=-1)
        assert same.mean() < 0.05 if occ.any() else True
        hidden += occ.sum()
    assert hidden > 0


def test_dense_ground_truth_marks_the_occluded_pixels_of_the_same_scene():
    """dense=True: the same pair and disparity, valid on every pixel; the pixels it adds
    are the occluded ones, whose disparity is the left view's own surface there."""
    kw = dict(min_disp=2, max_disp=40, length=4, seed=9, style="holes")
    vis, dense = SyntheticStereo(96, 192, **kw), SyntheticStereo(96, 192, dense=True, **kw)
    added = 0
    for i in range(4):
        a, b = vis[i], dense[i]
        assert all(np.array_equal(a[k], b[k]) for k in ("left", "right", "disp"))
        assert b["valid"].dtype == np.float32 and (b["valid"] == 1).all()
        occ = a["valid"] == 0
        added += occ.sum()
        x = np.arange(192)[None, :]
        # the left edge's band (match outside the right view) is among them, with its disparity
        assert occ[x - a["disp"] < 0].all() and np.isfinite(b["disp"][occ]).all()
    assert added > 0.05 * 4 * 96 * 192  # occlusions are a real share of a scene, not a border case
    # render_scene takes the flag too: frontal planes at whole disparities stay whole on every pixel
    s = render_scene(np.random.default_rng(3), 80, 160, 0, 32, noise=0.0, gain=0.0, integer=True, dense=True)
    assert (s["valid"] == 1).all() and (s["disp"] == np.rint(s["disp"])).all()


def test_photo_texture_is_the_photo_bilinear_and_mirrored():
    from train.data.synthetic import _PhotoTexture

    rng = np.random.default_rng(0)
    photo = rng.integers(0, 256, (20, 30, 3), dtype=np.uint8)
    one, zero = np.ones(3, np.float32), np.zeros(3, np.float32)
    tex = _PhotoTexture(photo, 1.0, 0.0, 0.0, 0.0, one, zero)
    yy, xx = np.mgrid[0:20, 0:30]
    got = tex(xx.ravel().astype(np.float64), yy.ravel().astype(np.float64)).reshape(20, 30, 3)
    np.testing.assert_array_equal(got, photo.astype(np.float32))
    # half-way points are the mean of the neighbours
    mid = tex(np.array([3.5]), np.array([4.0]))[0]
    np.testing.assert_allclose(mid, (photo[4, 3].astype(np.float32) + photo[4, 4]) / 2, rtol=0, atol=1e-4)
    # beyond the border the photo is mirrored: x = 29 + k shows column 29 - k, x = -k column k
    right = tex(np.array([29.0 + 5, -5.0]), np.array([2.0, 2.0]))
    np.testing.assert_array_equal(right, photo[2, [24, 5]].astype(np.float32))
    # gain and bias act per channel
    g, b = np.array([0.5, 1.0, 2.0], np.float32), np.array([1.0, -2.0, 3.0], np.float32)
    np.testing.assert_allclose(_PhotoTexture(photo, 1.0, 0.0, 0.0, 0.0, g, b)(np.array([7.0]), np.array([3.0]))[0],
                               photo[3, 7] * g + b, rtol=1e-6)


def test_photo_scenes_match_exactly_and_show_photos():
    from train.data.synthetic import SKIMAGE_PHOTOS, load_photos

    assert not any("motorcycle" in f for f in SKIMAGE_PHOTOS)  # the demo's evaluation pair stays unseen
    photos = load_photos("skimage")
    assert len(photos) == len(SKIMAGE_PHOTOS) and all(p.ndim == 3 and p.shape[2] == 3 for p in photos)
    assert max(max(p.shape[:2]) for p in photos) <= 768
    for seed in range(3):
        s = render_scene(np.random.default_rng(seed), 80, 160, 0, 32, noise=0.0, gain=0.0, integer=True,
                         photos=photos, photo_prob=1.0)
        d = s["disp"].astype(np.int64)
        yy, xx = np.mgrid[0:80, 0:160]
        v = s["valid"] > 0
        np.testing.assert_array_equal(s["right"][yy[v], (xx - d)[v]], s["left"][v])
    # slanted photo surfaces: the warp residue stays as small as with procedural textures
    ds = SyntheticStereo(96, 192, max_disp=32, length=4, seed=2, noise=0.0, gain=0.0, photos="skimage", photo_prob=1.0)
    for i in range(3):
        s = ds[i]
        v = s["valid"] > 0
        err = np.abs(warp_right(s["right"], s["disp"]) - s["left"].astype(np.float32)).mean(-1)
        assert np.median(err[v]) < 2.0, np.median(err[v])
    # a photo scene differs from the procedural scene of the same seed
    plain = SyntheticStereo(96, 192, max_disp=32, length=4, seed=2, noise=0.0, gain=0.0)[0]
    assert not np.array_equal(plain["left"], ds[0]["left"])


def test_photo_errors_name_the_problem(tmp_path):
    import pytest

    from ps_jax.fileio import ImageReadError
    from train.data.synthetic import load_photos

    missing = tmp_path / "nope.png"
    with pytest.raises(ImageReadError, match="nope.png"):
        load_photos([missing])
    cv2.imwrite(str(tmp_path / "small.png"), np.zeros((8, 40, 3), np.uint8))
    with pytest.raises(ValueError, match="too small: 40x8"):
        load_photos([tmp_path / "small.png"])
    with pytest.raises(ValueError, match="'skimage' or a list"):
        load_photos("imagenet")


def test_curved_surface_inverse_is_exact():
    from train.data.synthetic import _Layer

    rng = np.random.default_rng(5)
    for q in (-0.002, 0.0015):
        lay = _Layer(30.0, 0.05, -0.02, None, None, q, 80.0, 40.0)
        xl = rng.uniform(40, 120, 200)
        y = rng.uniform(10, 70, 200)
        xr = xl - lay.disp(xl, y)
        np.testing.assert_allclose(lay.left_x(xr, y), xl, rtol=0, atol=1e-9)


def test_real_style_scenes_stay_in_range_and_match():
    from train.data.synthetic import STYLES, SceneStyle, _make_scene

    # geometry of the "real" style without the photometric parts: the warp must still match
    geo = SceneStyle(curve_prob=1.0, thin_prob=0.3)
    curved = thin = 0
    for seed in range(4):
        layers = _make_scene(np.random.default_rng(seed), 96, 192, 0.0, 40.0, 8, style=geo)
        curved += sum(lay.q != 0 for lay in layers)
        thin += sum(lay.shape is not None and lay.shape[4] < 1.3 for lay in layers)
    assert curved >= 8 and thin >= 2, (curved, thin)
    ds = SyntheticStereo(96, 192, max_disp=40, length=4, seed=3, noise=0.0, gain=0.0, style=geo)
    assert_views_match(ds, 0.0, 40.0)
    # the full style: blur, gamma and colour balance make the views differ more, the geometry is the same
    full = SyntheticStereo(96, 192, max_disp=40, length=4, seed=3, noise=0.0, gain=0.0, style="real")
    a, b = ds[1], full[1]
    assert STYLES["real"].blur > 0
    assert not np.array_equal(a["left"], b["left"])
    # basic scenes draw nothing extra: the named style equals the default
    plain = SyntheticStereo(64, 128, max_disp=24, length=2, seed=1)[1]
    named = SyntheticStereo(64, 128, max_disp=24, length=2, seed=1, style="basic")[1]
    assert np.array_equal(plain["left"], named["left"]) and np.array_equal(plain["disp"], named["disp"])


def test_unknown_style_is_named():
    import pytest

    with pytest.raises(ValueError, match="unknown scene style 'photo'.*basic"):
        SyntheticStereo(64, 128, style="photo")


def test_far_style_reaches_small_disparities_and_stays_in_range():
    from train.data.synthetic import SceneStyle

    # the geometry of the "real" style (its photometric parts would blur the warp check)
    geo = lambda far_prob: SceneStyle(curve_prob=0.3, thin_prob=0.12, far_prob=far_prob)
    span, lo = 40.0, 2.0
    near_end = lambda s: (s["disp"] < lo + 0.15 * span).mean()  # share of pixels in the far 15 % of the range
    real = SyntheticStereo(64, 128, min_disp=lo, max_disp=lo + span, length=12, seed=5, noise=0.0, gain=0.0,
                           style=geo(0.0))
    far = SyntheticStereo(64, 128, min_disp=lo, max_disp=lo + span, length=12, seed=5, noise=0.0, gain=0.0,
                          style=geo(1.0))
    shares_real, shares_far = [], []
    for i in range(12):
        a, b = real[i], far[i]
        assert b["disp"].min() >= lo - 1e-4 and b["disp"].max() <= lo + span + 1e-4
        v = b["valid"] > 0
        err = np.abs(warp_right(b["right"], b["disp"]) - b["left"].astype(np.float32)).mean(-1)
        assert np.median(err[v]) < 2.0, np.median(err[v])
        shares_real.append(near_end(a))
        shares_far.append(near_end(b))
    # every far scene shows its background at the far end; the "real" ones hardly ever do
    assert min(shares_far) > 0.25 and np.mean(shares_far) > 0.5, shares_far
    assert np.mean(shares_real) < 0.02, shares_real
    # the named style draws far backgrounds for about half the scenes
    named = SyntheticStereo(64, 128, min_disp=lo, max_disp=lo + span, length=40, seed=5, style="far")
    n_far = sum(near_end(named[i]) > 0.3 for i in range(40))
    assert 10 <= n_far <= 30, n_far
    # far_prob 0 draws nothing extra: a "real" scene is the one the generator gave before the
    # field existed, so the earlier held-out sets stay valid (geometry only: the colours pass
    # through OpenCV's blur, whose last bit may differ between CPUs)
    s = SyntheticStereo(64, 128, min_disp=lo, max_disp=lo + span, length=2, seed=5, style="real")[1]
    got = (round(float(s["disp"].astype(np.float64).sum()), 3), int(s["valid"].sum()))
    assert got == (102807.348, 7022), got


def test_holes_style_shows_the_layers_behind_through_its_shapes():
    from train.data.synthetic import STYLES, SceneStyle, _make_scene

    # every shape perforated: each one covers part of its outline and leaves the rest to what is behind
    geo = SceneStyle(hole_prob=1.0)
    solid = {"ring": "ellipse", "frame": "rect", "grid": "rect"}
    kinds, open_shares = set(), []
    yy, xx = np.mgrid[0:96, 0:192]
    x, y = xx.ravel().astype(np.float64), yy.ravel().astype(np.float64)
    for seed in range(6):
        for lay in _make_scene(np.random.default_rng(seed), 96, 192, 0.0, 40.0, 6, style=geo)[1:]:
            kind = lay.shape[0]
            kinds.add(kind)
            outline = dataclasses.replace(lay, shape=(solid[kind],) + lay.shape[1:]).inside(x, y)
            covered = lay.inside(x, y)
            assert not (covered & ~outline).any(), kind  # nothing outside the outline
            if outline.sum() > 200:
                open_shares.append((kind, 1 - covered.sum() / outline.sum()))
    assert kinds == {"ring", "frame", "grid"}, kinds
    for kind, share in open_shares:
        assert 0.02 < share < 0.995, (kind, share)
    # the rendered scenes: the background shows inside the shapes, and the views still match
    assert_views_match(SyntheticStereo(96, 192, max_disp=40, length=6, seed=3, noise=0.0, gain=0.0, style=geo),
                       0.0, 40.0)
    # the named style is "far" with about a third of the shapes perforated (hole_prob 0 draws
    # nothing extra: the "real" scene pinned in the test above would change)
    named = [lay.shape[0] for seed in range(20)
             for lay in _make_scene(np.random.default_rng(seed), 96, 192, 0.0, 40.0, 6, style=STYLES["holes"])[1:]]
    share = np.mean([k in solid for k in named])
    assert 0.2 < share < 0.5, share
    assert STYLES["holes"] == dataclasses.replace(STYLES["far"], hole_prob=STYLES["holes"].hole_prob)


def test_floor_style_puts_the_scene_on_a_plain_ground_plane():
    from train.data.synthetic import STYLES, SceneStyle, _make_scene, _Plain

    geo = SceneStyle(floor_prob=1.0)
    h, w, lo, hi = 96, 192, 0.0, 40.0
    yy, xx = np.mgrid[0:h, 0:w]
    x, y = xx.ravel().astype(np.float64), yy.ravel().astype(np.float64)
    for seed in range(8):
        layers = _make_scene(np.random.default_rng(seed), h, w, lo, hi, 5, style=geo)
        back, floor = layers[0], layers[1]
        on = floor.inside(x, y)
        # below a horizon 35-75 % down the frame, everything from there to the bottom row
        rows = np.nonzero(on.reshape(h, w).any(1))[0]
        assert 0.3 * h < rows[0] < 0.8 * h and rows[-1] == h - 1, rows[[0, -1]]
        d = floor.disp(x[on], y[on])
        assert d.min() >= lo - 1e-6 and d.max() <= hi + 1e-6
        # rising towards the camera down the frame, from no further than the wall behind
        assert floor.c > 0 and abs(floor.b) < 0.06
        top = np.nonzero(on.reshape(h, w)[:, w // 2])[0][0]  # the horizon in the middle column
        assert floor.disp(w // 2, top) >= back.disp(w // 2, top) - 0.3
        # plain and shaded: its texture varies less than the surface it was made from
        assert isinstance(floor.texture, _Plain)
        plain, raw = floor.texture(x, y), floor.texture.texture(x, y)
        assert plain.std(0).max() < 0.61 * raw.std(0).max() + 1e-3
        assert plain.mean() <= raw.mean() + 1e-3
        # every object stands on it: its centre no further than the floor under its lowest row
        for lay in layers[2:]:
            cx, cy, ry = lay.shape[1], lay.shape[2], lay.shape[4]
            assert lay.disp(cx, cy) >= min(floor.disp(cx, min(cy + ry, h - 1.0)), hi) - 1e-6
    assert_views_match(SyntheticStereo(h, w, max_disp=hi, length=6, seed=5, noise=0.0, gain=0.0, style=geo), lo, hi)
    # the named style is "holes" with half the scenes on a floor; floor_prob 0 draws nothing extra
    assert STYLES["floor"] == dataclasses.replace(STYLES["holes"], floor_prob=0.5)
    floors = [isinstance(_make_scene(np.random.default_rng(s), h, w, lo, hi, 3, style=STYLES["floor"])[1].texture, _Plain)
              for s in range(40)]
    assert 0.3 < np.mean(floors) < 0.7, np.mean(floors)


def test_plain_style_cuts_the_contrast_of_a_third_of_the_other_surfaces():
    from train.data.synthetic import STYLES, SceneStyle, _make_scene, _Plain

    h, w, lo, hi = 96, 192, 0.0, 40.0
    yy, xx = np.mgrid[0:h, 0:w]
    x, y = xx.ravel().astype(np.float64), yy.ravel().astype(np.float64)
    every = SceneStyle(plain_prob=1.0)
    for seed in range(6):
        layers = _make_scene(np.random.default_rng(seed), h, w, lo, hi, 4, style=every)
        assert len(layers) == 5 and all(isinstance(lay.texture, _Plain) for lay in layers)
        for lay in layers:
            plain, raw = lay.texture(x, y), lay.texture.texture(x, y)
            # contrast 10-50 % of the surface's, brightness 50-100 % (the spread scales by both)
            assert 0.05 * raw.std(0).max() - 1e-3 < plain.std(0).max() < 0.51 * raw.std(0).max() + 1e-3
            assert 0.5 * raw.mean() - 1e-3 <= plain.mean() <= raw.mean() + 1e-3
    # a frontal integer scene (the exact-match check case) stays untouched
    assert not any(isinstance(lay.texture, _Plain)
                   for lay in _make_scene(np.random.default_rng(0), h, w, lo, hi, 4, integer=True, style=every))
    assert_views_match(SyntheticStereo(h, w, max_disp=hi, length=6, seed=5, noise=0.0, gain=0.0, style=every), lo, hi)
    # the named style is "floor" with a third of the other surfaces plain; the floor is cut once, not twice
    assert STYLES["plain"] == dataclasses.replace(STYLES["floor"], plain_prob=STYLES["plain"].plain_prob)
    shares, floors = [], 0
    for s in range(40):
        layers = _make_scene(np.random.default_rng(s), h, w, lo, hi, 6, style=STYLES["plain"])
        others = [layers[0]] + [lay for lay in layers[1:] if not (isinstance(lay.shape, tuple) and lay.shape[3] > h + w)]
        if len(others) < len(layers):
            floors += 1
            floor = next(lay for lay in layers[1:] if lay not in others)
            assert isinstance(floor.texture, _Plain) and not isinstance(floor.texture.texture, _Plain)
        shares += [isinstance(lay.texture, _Plain) for lay in others]
    assert 0.22 < np.mean(shares) < 0.45, np.mean(shares)
    assert 10 < floors < 30, floors


def test_joined_styles_draw_each_scene_from_one_of_them():
    import pytest
    from train.data.synthetic import render_scene

    h, w, n = 48, 96, 24
    kw = dict(max_disp=20.0, length=n, seed=11, noise=0.5)
    mixed = SyntheticStereo(h, w, style="floor+real", **kw)
    alone = {name: SyntheticStereo(h, w, style=name, **kw) for name in ("floor", "real")}
    picks = []
    for i in range(n):
        m = mixed[i]
        same = [name for name, ds in alone.items() if np.array_equal(ds[i]["left"], m["left"])
                and np.array_equal(ds[i]["right"], m["right"]) and np.array_equal(ds[i]["disp"], m["disp"])]
        assert len(same) == 1, (i, same)  # exactly the scene one style alone renders at that index
        picks.append(same[0])
    assert 6 <= picks.count("floor") <= 18, picks  # both drawn, about evenly
    # a single style draws no style pick: its scene i is still render_scene on the (seed, 7, i) stream
    direct = render_scene(np.random.default_rng([11, 7, 3]), h, w, 0.0, 20.0, (3, 9), 0.5, 0.05, style="floor")
    assert np.array_equal(direct["left"], alone["floor"][3]["left"])
    # a bad name in the list fails at once
    with pytest.raises(ValueError, match="unknown scene style 'flor'"):
        SyntheticStereo(h, w, style="floor+flor", **kw)
