"""Procedural stereo pairs with exact ground truth.

A scene is a slanted background plane plus several textured layers
(rectangles, ellipses, star polygons; in some styles rings, frames and lattices
that the layers behind show through), each a plane in disparity space
``d(x, y) = a + b*x + c*y`` over a shape drawn in left-image coordinates.
Every surface carries a continuous texture ``T(x, y)`` in those coordinates,
so both views are point samples of the same functions:

* left pixel ``(x, y)`` shows the front-most surface there (largest d);
* right pixel ``(xr, y)`` shows, for each surface, the left point
  ``xl = (xr + a + c*y) / (1 - b)`` (the inverse of ``xr = xl - d(xl, y)``),
  and again the front-most one wins.

Hence ``left(x, y) == right(x - d(x, y), y)`` holds exactly wherever the left
point is visible in the right view; ``valid`` marks those pixels (0 where the
point is hidden behind a nearer surface or its match leaves the frame). With
``dense=True`` every pixel is marked: an occluded left pixel still shows a surface of
known disparity, and dense ground truth (as SceneFlow's) teaches what to predict there,
which real benchmarks score ("all" pixels) and the visible-only mask never shows.

Optionally some surfaces carry real photographs instead (``photos=``; "skimage"
takes the sample photographs scikit-image ships, never its Motorcycle stereo pair,
which is the demo's evaluation pair): real image statistics narrow the gap to real
scenes, and a bilinear, mirror-tiled photo is still a continuous texture.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["SyntheticStereo", "SceneStyle", "STYLES", "render_scene", "load_photos", "SKIMAGE_PHOTOS"]

_EPS = 1e-3  # disparity margin for "a different surface is in front"

# scikit-image's bundled photographs (natural scenes, materials, microscopy, documents);
# motorcycle_*.png are left out on purpose: that pair is what the demo evaluates on
SKIMAGE_PHOTOS = ("astronaut.png", "brick.png", "camera.png", "cell.png", "chelsea.png", "coffee.png",
                  "coins.png", "grass.png", "gravel.png", "hubble_deep_field.jpg", "ihc.png", "moon.png",
                  "page.png", "retina.jpg", "rocket.jpg", "text.png")
_PHOTO_SIDE = 768  # larger photos are shrunk to this longest side on load


def load_photos(source):
    """"skimage" or a sequence of image paths -> tuple of uint8 [h, w, 3] arrays."""
    import cv2

    from ps_jax.fileio import read_image

    if isinstance(source, str) and source == "skimage":
        try:
            from importlib.resources import files

            base = files("skimage") / "data"
        except ModuleNotFoundError:
            raise RuntimeError("photo textures 'skimage' need scikit-image (pip install scikit-image)") from None
        paths = [str(base / f) for f in SKIMAGE_PHOTOS]
    elif isinstance(source, str):
        raise ValueError(f"photos must be 'skimage' or a list of image paths, got {source!r}")
    else:
        paths = [str(p) for p in source]
    out = []
    for path in paths:
        im = read_image(path)  # RGB uint8; grey tiled, alpha dropped; errors name the file
        side = max(im.shape[:2])
        if side > _PHOTO_SIDE:
            f = _PHOTO_SIDE / side
            im = cv2.resize(im, (round(im.shape[1] * f), round(im.shape[0] * f)), interpolation=cv2.INTER_AREA)
        if min(im.shape[:2]) < 16:
            raise ValueError(f"photo texture {path} is too small: {im.shape[1]}x{im.shape[0]} (need 16 px a side)")
        out.append(im)
    if not out:
        raise ValueError("no photo textures given")
    return tuple(out)


def _noise_octave(rng, cell, extent_h, extent_w, channels):
    """Random value grid for one octave: float32 [gh, gw, channels]."""
    gh = int(np.ceil(extent_h / cell)) + 3
    gw = int(np.ceil(extent_w / cell)) + 3
    return rng.random((gh, gw, channels), dtype=np.float32)


def _sample_grid(grid, cell, x, y, ox, oy):
    """Smooth (smoothstep-bilinear) lookup of ``grid`` [gh, gw, C] at points; [N, C]."""
    gh, gw, ch = grid.shape
    gx = ((x - ox) / cell).astype(np.float32)
    gy = ((y - oy) / cell).astype(np.float32)
    ix = np.clip(np.floor(gx).astype(np.int32), 0, gw - 2)
    iy = np.clip(np.floor(gy).astype(np.int32), 0, gh - 2)
    fx = gx - ix
    fy = gy - iy
    # smoothstep avoids visible grid creases in the texture
    fx = (fx * fx * (3 - 2 * fx))[:, None]
    fy = (fy * fy * (3 - 2 * fy))[:, None]
    flat = grid.reshape(gh * gw, ch)
    i00 = iy * gw + ix
    g00 = flat[i00]
    g01 = flat[i00 + 1]
    g10 = flat[i00 + gw]
    g11 = flat[i00 + gw + 1]
    top = g00 + (g01 - g00) * fx
    bot = g10 + (g11 - g10) * fx
    return top + (bot - top) * fy


@dataclass
class _Texture:
    """Continuous RGB texture: multi-octave value noise, optional stripes/checks."""

    base: np.ndarray  # float32 [3], mean colour 0..255
    colour: tuple  # (grid [gh, gw, 3], cell, weight): the coarsest octave, in colour
    octaves: list  # [(grid [gh, gw, 1], cell, weight)]: finer octaves, grey times tint
    tint: np.ndarray  # float32 [3]
    contrast: float
    wave: tuple | None  # (kind, fx, fy, phase, sharpness, amp, colour[3])
    ox: float
    oy: float

    def __call__(self, x, y):
        """Evaluate at float64 points ``x, y`` [N]; returns float32 [N, 3] 0..255."""
        grid, cell, w = self.colour
        acc = w * (_sample_grid(grid, cell, x, y, self.ox, self.oy) - 0.5)
        if self.octaves:
            grey = np.zeros((x.shape[0], 1), np.float32)
            for grid, cell, w in self.octaves:
                grey += w * (_sample_grid(grid, cell, x, y, self.ox, self.oy) - 0.5)
            acc = acc + grey * self.tint
        out = self.base + self.contrast * acc
        if self.wave is not None:
            kind, fx, fy, ph, sharp, amp, col = self.wave
            s = np.sin(2 * np.pi * (fx * x + fy * y) + ph)
            if kind == "check":
                s = s * np.sin(2 * np.pi * (-fy * x + fx * y) + ph)
            s = np.tanh(sharp * s).astype(np.float32)
            out = out + amp * s[:, None] * col
        return out


def _make_texture(rng, extent_h, extent_w, ox, oy):
    """Random texture spanning several frequency bands (fine grain to large blobs)."""
    base = rng.uniform(30, 225, 3).astype(np.float32)
    # varied frequency content: finest cell 2.5..12 px (finer would alias like no real lens does)
    finest = float(np.exp(rng.uniform(np.log(2.5), np.log(12))))
    n_oct = int(rng.integers(2, 5))
    persistence = rng.uniform(0.4, 0.9)
    octaves = []
    w = 1.0
    for k in range(n_oct):
        cell = finest * 2.0 ** (n_oct - 1 - k)
        # colour lives in the coarsest band; finer bands are grey (3x cheaper)
        grid = _noise_octave(rng, cell, extent_h, extent_w, 3 if k == 0 else 1)
        octaves.append((grid, cell, w))
        w *= persistence  # finer octaves weigh less, like natural images
    tint = (1.0 + 0.3 * rng.uniform(-1, 1, 3)).astype(np.float32)
    contrast = float(rng.uniform(20, 160))
    # some surfaces are nearly uniform, as real walls and skies are
    if rng.random() < 0.15:
        contrast *= 0.1
    wave = None
    if rng.random() < 0.35:
        period = float(np.exp(rng.uniform(np.log(4), np.log(40))))
        ang = rng.uniform(0, np.pi)
        wave = (
            "check" if rng.random() < 0.4 else "stripe",
            np.cos(ang) / period,
            np.sin(ang) / period,
            rng.uniform(0, 2 * np.pi),
            float(rng.uniform(0.5, 6)),
            float(rng.uniform(15, 70)),
            rng.uniform(-1, 1, 3).astype(np.float32),
        )
    return _Texture(base, octaves[0], octaves[1:], tint, contrast, wave, ox, oy)


def _mirror(t, n):
    """Fold coordinates into [0, n-1] by mirror tiling (continuous across the seams)."""
    period = 2.0 * (n - 1)
    t = np.mod(t, period)
    return np.where(t > n - 1, period - t, t)


@dataclass
class _PhotoTexture:
    """A photograph on a surface: similarity-mapped, mirror-tiled, bilinear."""

    photo: np.ndarray  # uint8 [h, w, 3]
    scale: float  # texture pixels per image pixel
    angle: float
    ox: float
    oy: float
    gain: np.ndarray  # float32 [3]
    bias: np.ndarray  # float32 [3]

    def __call__(self, x, y):
        """Evaluate at float64 points ``x, y`` [N]; returns float32 [N, 3] 0..255."""
        h, w = self.photo.shape[:2]
        ca, sa = np.cos(self.angle), np.sin(self.angle)
        u = _mirror(self.scale * (ca * x + sa * y) + self.ox, w)
        v = _mirror(self.scale * (-sa * x + ca * y) + self.oy, h)
        iu = np.minimum(np.floor(u).astype(np.int64), w - 2)
        iv = np.minimum(np.floor(v).astype(np.int64), h - 2)
        fu = (u - iu).astype(np.float32)[:, None]
        fv = (v - iv).astype(np.float32)[:, None]
        flat = self.photo.reshape(h * w, 3)
        i00 = iv * w + iu
        g = lambda i: flat[i].astype(np.float32)
        top = g(i00) + (g(i00 + 1) - g(i00)) * fu
        bot = g(i00 + w) + (g(i00 + w + 1) - g(i00 + w)) * fu
        return (top + (bot - top) * fv) * self.gain + self.bias


def _make_photo_texture(rng, photos):
    photo = photos[int(rng.integers(len(photos)))]
    h, w = photo.shape[:2]
    # 0.5x..2x the photo's own pixel size: magnified more, it would be a blur
    scale = float(np.exp(rng.uniform(np.log(0.5), np.log(2.0))))
    angle = float(rng.uniform(-np.pi, np.pi)) if rng.random() < 0.5 else 0.0
    ox, oy = rng.uniform(0, 2 * (w - 1)), rng.uniform(0, 2 * (h - 1))
    gain = (rng.uniform(0.6, 1.3) * (1.0 + 0.15 * rng.uniform(-1, 1, 3))).astype(np.float32)
    bias = rng.uniform(-30, 30, 3).astype(np.float32)
    return _PhotoTexture(photo, scale, angle, ox, oy, gain, bias)


@dataclass(frozen=True)
class SceneStyle:
    """What a scene may contain beyond textured slanted planes (all off: the basic scenes).

    curve_prob: share of shapes that are curved (a paraboloid in disparity, bulging
    towards or away from the camera); thin_prob: share of shapes that are thin bars
    (0.6..2.5 px wide, like cables, spokes, railings); blur: largest Gaussian defocus
    sigma in px (each view its own, within 20 %); gamma: largest per-view gamma change;
    channel_gain: largest per-view, per-channel gain change (colour balance); noise_min:
    the sensor-noise std is drawn from [noise_min, noise] per pair when set; far_prob:
    share of scenes whose background lies at the range's far end, as a distant wall or
    sky does (three corners drawn within 15 % of the span above dmin, lifted where the
    fourth would fall below dmin), where otherwise it starts 15 % into the range;
    hole_prob: share of the other shapes that are perforated, so the surfaces behind show
    through them as through a wheel's rim, a window frame, a shelf or a fence: a ring (its
    rim 8-45 % of its radius), or a frame or a lattice of bars 1.5-6 px wide;
    floor_prob: share of scenes with a ground plane (a floor, a road) from a horizon row
    (35-75 % down the frame, tilted up to 0.08 rad) to the bottom, its disparity rising
    from the background's at the horizon towards the range's near end (at most 0.6 px per
    row) and its texture plain and shaded (contrast 15-60 %, brightness 40-100 % of the
    surface's), as concrete or tarmac under objects is; plain_prob: share of the other
    surfaces (the background and the shapes) whose texture is cut the same way (contrast
    10-50 %, brightness 50-100 %), as painted walls, plastic and lacquered metal are,
    where matching must be exact on weak texture.
    """

    curve_prob: float = 0.0
    thin_prob: float = 0.0
    blur: float = 0.0
    gamma: float = 0.0
    channel_gain: float = 0.0
    noise_min: float | None = None
    far_prob: float = 0.0
    hole_prob: float = 0.0
    floor_prob: float = 0.0
    plain_prob: float = 0.0


# named styles: "basic" is what the first default weights were trained on; "far" is "real"
# with half the backgrounds distant (real scenes reach small disparities; "real" rarely does);
# "holes" is "far" with a third of the shapes perforated (real objects are not solid discs);
# "floor" is "holes" with half the scenes standing on a plain, shaded ground plane;
# "plain" is "floor" with a third of the other surfaces weakly textured too
STYLES = {
    "basic": SceneStyle(),
    "real": SceneStyle(curve_prob=0.3, thin_prob=0.12, blur=1.2, gamma=0.15, channel_gain=0.08, noise_min=0.3),
    "far": SceneStyle(curve_prob=0.3, thin_prob=0.12, blur=1.2, gamma=0.15, channel_gain=0.08, noise_min=0.3,
                      far_prob=0.5),
    "holes": SceneStyle(curve_prob=0.3, thin_prob=0.12, blur=1.2, gamma=0.15, channel_gain=0.08, noise_min=0.3,
                        far_prob=0.5, hole_prob=0.33),
    "floor": SceneStyle(curve_prob=0.3, thin_prob=0.12, blur=1.2, gamma=0.15, channel_gain=0.08, noise_min=0.3,
                        far_prob=0.5, hole_prob=0.33, floor_prob=0.5),
    "plain": SceneStyle(curve_prob=0.3, thin_prob=0.12, blur=1.2, gamma=0.15, channel_gain=0.08, noise_min=0.3,
                        far_prob=0.5, hole_prob=0.33, floor_prob=0.5, plain_prob=0.33),
}


def _styles(style) -> tuple:
    """A SceneStyle, a name of STYLES, or names joined by '+' -> the styles a dataset draws from."""
    if isinstance(style, str) and "+" in style:
        return tuple(_style(s) for s in style.split("+"))
    return (_style(style),)


def _style(style) -> SceneStyle:
    if isinstance(style, SceneStyle):
        return style
    if style not in STYLES:
        raise ValueError(f"unknown scene style {style!r}; choose one of {sorted(STYLES)}")
    return STYLES[style]


@dataclass
class _Layer:
    """A surface ``d = a + b*x + c*y + q*((x-qx)^2 + (y-qy)^2)`` over a shape (None = everywhere).

    q = 0 is a plane; otherwise a paraboloid whose slope stays well below 1, so every
    right-view x has one left-view point on it (the root taken below).
    """

    a: float
    b: float
    c: float
    shape: tuple | None
    texture: object  # _Texture or _PhotoTexture
    q: float = 0.0
    qx: float = 0.0
    qy: float = 0.0

    def disp(self, x, y):
        d = self.a + self.b * x + self.c * y
        if self.q:
            d = d + self.q * ((x - self.qx) ** 2 + (y - self.qy) ** 2)
        return d

    def left_x(self, xr, y):
        """Left x whose point lands at right x ``xr`` on row ``y`` (NaN where none does)."""
        if not self.q:
            return (xr + self.a + self.c * y) / (1.0 - self.b)
        # x - d(x, y) = xr is  q x^2 - B x + C = 0; the root that tends to C / B as q -> 0
        q = self.q
        big_b = 1.0 - self.b + 2.0 * q * self.qx
        big_c = self.a + self.c * y + q * (self.qx ** 2 + (y - self.qy) ** 2) + xr
        disc = big_b * big_b - 4.0 * q * big_c
        with np.errstate(invalid="ignore"):
            root = 2.0 * big_c / (big_b + np.sqrt(disc))
        return np.where(disc >= 0, root, np.nan)

    def inside(self, x, y):
        """bool mask of points inside the shape."""
        if self.shape is None:
            return np.ones(np.shape(x), bool)
        kind, cx, cy, rx, ry, ang, extra = self.shape
        r = max(rx, ry) * 1.42
        # cheap box test first; most points are far from a given shape
        out = np.zeros(np.shape(x), bool)
        near = np.nonzero((np.abs(x - cx) <= r) & (np.abs(y - cy) <= r))[0]
        if near.size == 0:
            return out
        ca, sa = np.cos(ang), np.sin(ang)
        dx, dy = x[near] - cx, y[near] - cy
        u = (dx * ca + dy * sa) / rx
        v = (-dx * sa + dy * ca) / ry
        if kind == "ellipse":
            hit = u * u + v * v <= 1.0
        elif kind == "rect":
            hit = (np.abs(u) <= 1.0) & (np.abs(v) <= 1.0)
        elif kind == "ring":  # extra: the hole's radius as a share of the outer one
            rr = u * u + v * v
            hit = (rr <= 1.0) & (rr >= extra * extra)
        elif kind in ("frame", "grid"):  # extra: (bar width px, lattice period px, phase u, phase v)
            bw, period, pu, pv = extra
            lu, lv = u * rx, v * ry  # shape coordinates in pixels
            hit = (np.abs(lu) <= rx) & (np.abs(lv) <= ry)
            bar = (np.abs(lu) >= rx - bw) | (np.abs(lv) >= ry - bw)
            if kind == "grid":
                bar |= ((lu - pu) % period < bw) | ((lv - pv) % period < bw)
            hit &= bar
        else:
            # star polygon: find the sector, then test against its edge a->b
            angles, radii = extra
            phi = np.arctan2(v, u) % (2 * np.pi)
            k = np.searchsorted(angles, phi, side="right") - 1
            k1 = (k + 1) % len(angles)
            ax, ay = radii[k] * np.cos(angles[k]), radii[k] * np.sin(angles[k])
            bx, by = radii[k1] * np.cos(angles[k1]), radii[k1] * np.sin(angles[k1])
            hit = (bx - ax) * (v - ay) - (by - ay) * (u - ax) >= 0
        out[near] = hit
        return out


def _make_scene(rng, h, w, dmin, dmax, n_layers, slant=0.25, integer=False, photos=None, photo_prob=0.5,
                style=STYLES["basic"]):
    """Background plane (then a floor, by the style) then ``n_layers`` shapes; list of _Layer.

    slant: largest |dd/dx|, |dd/dy| of a layer; integer: frontal planes at whole
    disparities (a check case where views match without interpolation); photos:
    uint8 [h, w, 3] arrays that each surface shows with probability photo_prob;
    style: a SceneStyle (curved surfaces, thin bars).
    """
    span = dmax - dmin
    q = 0.15 * span
    # background disparity at three corners; the fourth stays within [dmin, dmin+0.45 span]
    u00, u10, u01 = rng.uniform(dmin + q, dmin + 2 * q, 3)
    # the style's draw comes only when it is on, so other scenes stay as they were
    if style.far_prob > 0 and rng.random() < style.far_prob:
        u00, u10, u01 = rng.uniform(dmin, dmin + q, 3)
        lift = max(dmin - (u10 + u01 - u00), 0.0)  # the fourth corner stays in range too
        u00, u10, u01 = u00 + lift, u10 + lift, u01 + lift
    b = (u10 - u00) / w
    c = (u01 - u00) / h
    if integer:
        u00, b, c = float(np.round(u00)), 0.0, 0.0
    extent_h, extent_w = h + 8, w + dmax + 16
    ox, oy = -8.0, -4.0

    def raw_texture():
        # the procedural path draws nothing extra, so scenes without photos stay as they were
        if photos and rng.random() < photo_prob:
            return _make_photo_texture(rng, photos)
        return _make_texture(rng, extent_h, extent_w, ox, oy)

    def texture():
        tex = raw_texture()
        # drawn only when the style has it, so other styles' scenes stay as they were
        if style.plain_prob > 0 and not integer and rng.random() < style.plain_prob:
            tex = _plain(rng, tex, h, w, (0.1, 0.5), (0.5, 1.0))
        return tex

    layers = [_Layer(u00, b, c, None, texture())]
    floor = None
    if style.floor_prob > 0 and not integer and rng.random() < style.floor_prob:
        floor = _floor(rng, h, w, dmin, dmax, layers[0], raw_texture())
        layers.append(floor)
    for _ in range(n_layers):
        kind = rng.choice(["ellipse", "rect", "poly"], p=[0.3, 0.35, 0.35])
        # sizes from small props to half the frame
        r = float(np.exp(rng.uniform(np.log(0.04 * h), np.log(0.5 * h))))
        rx = r * float(np.exp(rng.uniform(-0.6, 0.6)))
        ry = r * float(np.exp(rng.uniform(-0.6, 0.6)))
        # the style's draws come only when it is on, so basic scenes stay as they were
        thin = style.thin_prob > 0 and rng.random() < style.thin_prob
        if thin:
            # a long bar a pixel or two wide (half-width 0.3..1.25 px)
            kind, rx, ry = "rect", float(rng.uniform(0.15, 0.6) * w), float(rng.uniform(0.3, 1.25))
        holed = not thin and style.hole_prob > 0 and rng.random() < style.hole_prob
        cx = rng.uniform(-0.1 * w, 1.1 * w)
        cy = rng.uniform(-0.1 * h, 1.1 * h)
        ang = rng.uniform(0, np.pi)
        extra = None
        if holed:
            kind = str(rng.choice(["ring", "frame", "grid"]))
            # big enough that the hole shows what is behind it
            rx, ry = max(rx, 0.08 * h), max(ry, 0.08 * h)
            bw = float(rng.uniform(1.5, 6.0))  # drawn for rings too: the stream the recipe trained on
            if kind == "ring":
                extra = float(rng.uniform(0.55, 0.92))
            else:
                period = float(rng.uniform(3.0, 8.0) * bw)
                extra = (bw, period, float(rng.uniform(0, period)), float(rng.uniform(0, period)))
        if kind == "poly":
            nv = int(rng.integers(4, 10))
            # jittered angles keep every gap below pi, so the polygon stays star-shaped
            angles = (np.arange(nv) + rng.uniform(0, 0.8, nv)) * (2 * np.pi / nv)
            angles[0] = 0.0  # sector search needs a vertex at angle 0
            extra = (angles, rng.uniform(0.5, 1.0, nv))
        d0 = rng.uniform(dmin + 0.2 * span, dmax)
        if floor is not None:
            # objects stand on the floor: the centre's disparity >= the floor's under the lowest row
            d0 = max(d0, min(float(floor.disp(cx, min(cy + ry, h - 1.0))), dmax))
        # slant limited so that the plane stays in [dmin, dmax] over the shape
        room = max(min(d0 - dmin, dmax - d0), 0.0)
        reach = max(rx, ry) * 1.5
        smax = min(slant, room / (2 * reach))
        lb, lc = rng.uniform(-smax, smax, 2)
        q = 0.0
        if not thin and style.curve_prob > 0 and rng.random() < style.curve_prob:
            # the paraboloid's own slope (2 q reach) and rise (q reach^2) share the room with the plane's
            qmax = min(room / (2 * reach * reach), slant / (2 * reach))
            q = float(rng.uniform(0.3, 1.0) * qmax * rng.choice([-1.0, 1.0]))
        if integer:
            d0, lb, lc, q = float(np.round(d0)), 0.0, 0.0, 0.0
        a = d0 - lb * cx - lc * cy
        tex = texture()
        layers.append(_Layer(a, lb, lc, (kind, cx, cy, rx, ry, ang, extra), tex, q, cx, cy))
    return layers


@dataclass
class _Plain:
    """A texture with its contrast cut and its brightness lowered about its mean colour."""

    texture: object
    mean: np.ndarray  # float32 [3]
    contrast: float
    gain: float

    def __call__(self, x, y):
        return self.gain * (self.mean + self.contrast * (self.texture(x, y) - self.mean))


def _floor(rng, h, w, dmin, dmax, back, tex):
    """The ground plane of SceneStyle.floor_prob over background ``back``; a _Layer."""
    yh = float(rng.uniform(0.35, 0.75) * h)
    ang = float(rng.uniform(-0.08, 0.08))
    ca, sa = np.cos(ang), np.sin(ang)
    # s: distance below the horizon along the tilted vertical; the disparity is dh + g s
    dh = min(float(back.disp(w / 2, yh)) + float(rng.uniform(0.0, 0.1)) * (dmax - dmin), dmax)
    s_max = max(-(x - w / 2) * sa + (h - 1 - yh) * ca for x in (0.0, w - 1.0))
    target = float(rng.uniform(dh + 0.3 * (dmax - dh), dmax))
    g = min((target - dh) / s_max, 0.6)
    b, c = -g * sa, g * ca
    big = 2.0 * (h + w)  # a square whose top edge is the horizon and which covers the frame below it
    shape = ("rect", w / 2 - big * sa, yh + big * ca, big, big, ang, None)
    return _Layer(dh - b * (w / 2) - c * yh, b, c, shape, _plain(rng, tex, h, w, (0.15, 0.6), (0.4, 1.0)))


def _plain(rng, tex, h, w, contrast, gain):
    """``tex`` with its contrast cut to a draw from ``contrast`` and its brightness to one
    from ``gain`` (fractions), about its mean colour over the frame; a _Plain."""
    gy, gx = np.mgrid[0:h:8, 0:w:8]
    mean = tex(gx.ravel().astype(np.float64), gy.ravel().astype(np.float64)).mean(0)
    return _Plain(tex, mean.astype(np.float32), float(rng.uniform(*contrast)), float(rng.uniform(*gain)))


def _front(layers, xs_of, y):
    """Front-most surface per point. xs_of(layer) -> that layer's left x.

    Returns (index int64 [N], disparity float64 [N], left x float64 [N]).
    """
    best = np.full(y.shape, -np.inf)
    idx = np.zeros(y.shape, np.int64)
    bx = np.zeros(y.shape)
    for k, lay in enumerate(layers):
        x = xs_of(lay)
        d = lay.disp(x, y)
        hit = lay.inside(x, y) & (d > best)
        best = np.where(hit, d, best)
        idx = np.where(hit, k, idx)
        bx = np.where(hit, x, bx)
    return idx, best, bx


def _shade(layers, idx, x, y):
    """Evaluate each point's surface texture; float32 [N, 3]."""
    out = np.empty((x.shape[0], 3), np.float32)
    for k, lay in enumerate(layers):
        sel = np.nonzero(idx == k)[0]
        if sel.size:
            out[sel] = lay.texture(x[sel], y[sel])
    return out


def render_scene(rng, height, width, min_disp=0.0, max_disp=64.0, n_layers=(3, 9), noise=1.5, gain=0.05,
                 slant=0.25, integer=False, photos=None, photo_prob=0.5, style="basic", dense=False):
    """Render one scene (noise: sensor noise std; gain: max per-view gain change;
    photos: optional uint8 [h, w, 3] textures, each surface's with photo_prob;
    style: a SceneStyle or the name of one in STYLES; dense: ``valid`` 1 on every pixel,
    occluded ones included, instead of the visible ones only; the scene is the same).

    Returns a dict with ``left``/``right`` uint8 [H, W, 3], ``disp`` float32
    [H, W] (left view, x_right = x_left - disp) and ``valid`` float32 [H, W].
    """
    h, w = height, width
    yy, xx = np.mgrid[0:h, 0:w]
    x = xx.ravel().astype(np.float64)
    y = yy.ravel().astype(np.float64)
    nl = int(rng.integers(n_layers[0], n_layers[1] + 1))
    style = _style(style)
    layers = _make_scene(rng, h, w, float(min_disp), float(max_disp), nl, slant, integer, photos, photo_prob, style)

    li, ld, lx = _front(layers, lambda lay: x, y)
    ri, _, rx = _front(layers, lambda lay: lay.left_x(x, y), y)
    left = _shade(layers, li, lx, y)
    right = _shade(layers, ri, rx, y)

    # a left point is seen in the right view iff no surface is in front at x - d
    xr = x - ld
    if dense:  # every left pixel shows a surface of known disparity: no visibility test
        valid = np.ones(h * w, bool)
    else:
        valid = (xr >= 0) & (xr <= w - 1)
        for k, lay in enumerate(layers):
            xl = lay.left_x(xr, y)
            in_front = lay.inside(xl, y) & (lay.disp(xl, y) > ld + _EPS) & (li != k)
            valid &= ~in_front

    if style.blur > 0:
        left, right = _defocus(rng, left.reshape(h, w, 3), right.reshape(h, w, 3), style.blur)
    if style.gamma > 0 or style.channel_gain > 0:
        left, right = (_tone(rng, v, style) for v in (left, right))
    if style.noise_min is not None:
        noise = float(rng.uniform(style.noise_min, max(noise, style.noise_min)))
    # per-view gain and sensor noise, so views are not bit-identical
    gains = rng.uniform(1 - gain, 1 + gain, 2).astype(np.float32)
    left = left * gains[0] + rng.normal(0, noise, left.shape).astype(np.float32)
    right = right * gains[1] + rng.normal(0, noise, right.shape).astype(np.float32)
    to_u8 = lambda im: np.clip(np.rint(im), 0, 255).astype(np.uint8).reshape(h, w, 3)
    return {
        "left": to_u8(left),
        "right": to_u8(right),
        "disp": ld.astype(np.float32).reshape(h, w),
        "valid": valid.astype(np.float32).reshape(h, w),
    }


def _defocus(rng, left, right, max_sigma):
    """The same lens defocus in both views, each within 20 % of a sigma up to max_sigma; [N, 3] each."""
    import cv2

    sigma = float(rng.uniform(0.0, max_sigma))
    out = []
    for v in (left, right):
        s = sigma * float(rng.uniform(0.8, 1.2))
        out.append(cv2.GaussianBlur(v, (0, 0), s).reshape(-1, 3) if s > 0.05 else v.reshape(-1, 3))
    return out


def _tone(rng, im, style):
    """A view's own gamma and colour balance (cameras of a rig differ); float32 [N, 3] 0..255."""
    g = float(rng.uniform(1 - style.gamma, 1 + style.gamma))
    cg = (1.0 + rng.uniform(-style.channel_gain, style.channel_gain, 3)).astype(np.float32)
    return 255.0 * np.power(np.clip(im, 0, 255) / 255.0, g).astype(np.float32) * cg


class SyntheticStereo:
    """Deterministic random-access dataset of procedural stereo pairs.

    ``ds[i]`` depends only on ``(seed, i)`` and returns the dict of
    :func:`render_scene` plus ``sparse=False`` and ``dilate=False`` so it can go
    through the training augmentor like a file dataset. ``style``: a SceneStyle,
    a name of STYLES, or names joined by '+' ("floor+real": each scene one of them,
    drawn evenly from its own stream of ``(seed, i)``). ``dense``: the ground truth on
    every pixel, occluded ones included (see :func:`render_scene`).
    """

    def __init__(self, height=256, width=512, min_disp=0.0, max_disp=64.0, length=100_000,
                 seed=0, n_layers=(3, 9), noise=1.5, gain=0.05, photos=None, photo_prob=0.5, style="basic",
                 dense=False):
        self.height, self.width = int(height), int(width)
        self.min_disp, self.max_disp = float(min_disp), float(max_disp)
        self.length, self.seed = int(length), int(seed)
        self.n_layers, self.noise, self.gain = tuple(n_layers), float(noise), float(gain)
        # photos: None, "skimage" or image paths; read once, here, so a bad path fails at once
        self.photos, self.photo_prob = load_photos(photos) if photos else None, float(photo_prob)
        # "a+b": each scene one of the styles, evenly; an unknown name fails here, not in a loader worker
        self.styles = _styles(style)
        self.dense = bool(dense)

    def __len__(self):
        return self.length

    def __getitem__(self, index):
        if not 0 <= index < self.length:
            raise IndexError(index)
        rng = np.random.default_rng([self.seed, 7, int(index)])
        style = self.styles[0]
        if len(self.styles) > 1:  # its own stream: a scene is the one its style alone would render
            style = self.styles[np.random.default_rng([self.seed, 8, int(index)]).integers(len(self.styles))]
        out = render_scene(rng, self.height, self.width, self.min_disp, self.max_disp,
                           self.n_layers, self.noise, self.gain, photos=self.photos, photo_prob=self.photo_prob,
                           style=style, dense=self.dense)
        out["sparse"] = False
        out["dilate"] = False
        return out

    def samples(self):
        """Every pair as a ``ps_jax.datasets.Sample`` named by its index (for ``ps_jax.evaluate``)."""
        from ps_jax.datasets import Sample

        pairs = (self[i] for i in range(len(self)))
        return [Sample(str(i), d["left"], d["right"], d["disp"], d["valid"]) for i, d in enumerate(pairs)]
