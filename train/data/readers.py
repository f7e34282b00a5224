"""Training dataset readers and the mixes of the original recipe.

Each reader globs one dataset's native layout under its root and returns a
list of :class:`Sample` (file paths plus how to decode the ground truth).
:class:`FileDataset` turns such a list into a random-access dataset of
decoded arrays. Left/right/GT lists come from independently sorted globs and
are paired by position, as in the original code.
"""

from __future__ import annotations

import functools
import glob
import json
import os
from dataclasses import dataclass
from typing import Callable

import cv2
import numpy as np

from ps_jax import fileio

__all__ = [
    "Sample", "FileDataset", "READERS", "MIXES", "build_mix",
    "sceneflow", "foundation_stereo", "tartanair", "crestereo", "falling_things",
    "vkitti2", "kitti",
]

VKITTI2_FX = 725.0087
VKITTI2_BASELINE = 0.532725  # metres


@dataclass(frozen=True)
class Sample:
    """One training pair. ``decode(disp_path) -> (disp, valid)``, float32 [H, W] each."""

    left: str
    right: str
    disp: str
    decode: Callable
    sparse: bool = False
    dilate: bool = False  # Scene Flow Driving: dilate the disparity before augmenting


def load(sample: Sample) -> dict:
    """Read a sample: left/right uint8 [H, W, 3] RGB, disp/valid float32 [H, W], flags."""
    disp, valid = sample.decode(sample.disp)
    return {
        "left": fileio.read_image(sample.left),
        "right": fileio.read_image(sample.right),
        "disp": np.asarray(disp, np.float32),
        "valid": np.asarray(valid, np.float32),
        "sparse": sample.sparse,
        "dilate": sample.dilate,
    }


class FileDataset:
    """Random-access view of a sample list; ``ds[i]`` is ``load(samples[i])``.

    A file that is missing or does not decode raises
    :class:`train.data.loader.BadSample` naming the sample's files.
    """

    def __init__(self, samples):
        self.samples = list(samples)

    def __len__(self):
        return len(self.samples)

    def __getitem__(self, index):
        from train.data.loader import BadSample

        s = self.samples[index]
        try:
            return load(s)
        except (OSError, ValueError, cv2.error) as e:  # ImageReadError is a ValueError/OSError
            raise BadSample(f"{e} (left {s.left}, right {s.right}, disparity {s.disp})") from e


# ---------------------------------------------------------------------------
# ground-truth decoders (module level so that worker processes can pickle them)


def _positive(disp):
    return disp, (disp > 0).astype(np.float32)


def _read_u16(path):
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise fileio.ImageReadError("cannot decode image", path)
    return raw


def decode_pfm(path):
    """Scene Flow PFM; valid = disp > 0."""
    return _positive(fileio.read_pfm(path))


def decode_rgb_disparity(path):
    """FoundationStereo RGB PNG: (R*255*255 + G*255 + B) / 1000."""
    rgb = fileio.read_image(path).astype(np.float64)
    return _positive(((rgb[..., 0] * 255 * 255 + rgb[..., 1] * 255 + rgb[..., 2]) / 1000.0).astype(np.float32))


def decode_tartanair(path):
    """TartanAir depth (metres, .npy) -> 80 / depth (fx 320 px, baseline 0.25 m)."""
    depth = np.load(path).astype(np.float32)
    with np.errstate(divide="ignore"):
        return _positive(np.float32(80.0) / depth)


def decode_crestereo(path):
    """CREStereo uint16 PNG / 32."""
    return _positive(_read_u16(path).astype(np.float32) / np.float32(32.0))


def decode_falling_things(path, fx):
    """Falling Things depth (0.1 mm units) -> fx * 6 * 100 / depth; depth 0 gives +inf (kept valid)."""
    depth = _read_u16(path).astype(np.float32)
    with np.errstate(divide="ignore"):
        return _positive(np.float32(fx * 6.0 * 100.0) / depth)


def decode_vkitti2(path):
    """Virtual KITTI 2 depth (uint16 cm, 65535 = sky) -> fx * B / depth; sky invalid."""
    depth = _read_u16(path)
    sky = depth >= 65535
    with np.errstate(divide="ignore"):
        disp = np.float32(VKITTI2_FX * VKITTI2_BASELINE * 100.0) / depth.astype(np.float32)
    disp = np.where(sky | (depth == 0), 0.0, disp).astype(np.float32)
    return _positive(disp)


def decode_kitti(path):
    """KITTI uint16 PNG / 256, 0 = no ground truth."""
    return fileio.read_kitti_png(path)


# ---------------------------------------------------------------------------
# readers


def _check_root(name, root):
    if root is None or not os.path.isdir(root):
        raise FileNotFoundError(f"{name}: dataset root {root!r} is not a folder")


def _glob(root, pattern, recursive=False):
    return sorted(glob.glob(os.path.join(root, pattern), recursive=recursive))


def _pair(name, root, lefts, rights, disps, decode, sparse=False):
    if not lefts:
        raise FileNotFoundError(f"{name}: no images found under {root!r}")
    if not len(lefts) == len(rights) == len(disps):
        raise ValueError(
            f"{name}: {len(lefts)} left, {len(rights)} right and {len(disps)} disparity files under {root!r}"
        )
    return [Sample(l, r, d, decode, sparse) for l, r, d in zip(lefts, rights, disps)]


def sceneflow(root):
    """Scene Flow finalpass TRAIN: FlyingThings3D, Monkaa and Driving in one tree.

    Left ``frames_finalpass/TRAIN/*/*/left/*.png`` (Things), ``TRAIN/*/left``
    (Monkaa), ``TRAIN/*/*/*/left`` (Driving); right and PFM paths are derived.
    """
    _check_root("sceneflow", root)
    patterns = ["frames_finalpass/TRAIN/*/*/left/*.png", "frames_finalpass/TRAIN/*/left/*.png",
                "frames_finalpass/TRAIN/*/*/*/left/*.png"]
    out = []
    for pattern in patterns:
        for left in _glob(root, pattern):
            # rewrite below the root only, so a root whose name holds "left" stays intact
            rel = os.path.relpath(left, root)
            right = os.path.join(root, rel.replace("left", "right"))
            disp = os.path.join(root, rel.replace("frames_finalpass", "disparity").replace(".png", ".pfm"))
            out.append(Sample(left, right, disp, decode_pfm, False, "mm_focallength" in rel))
    if not out:
        raise FileNotFoundError(f"sceneflow: no frames_finalpass/TRAIN images found under {root!r}")
    return out


def foundation_stereo(root):
    """FoundationStereo: ``*/dataset/data/{left,right}/rgb/*.jpg``, ``left/disparity/*.png``."""
    _check_root("foundation_stereo", root)
    base = "*/dataset/data"
    return _pair("foundation_stereo", root, _glob(root, f"{base}/left/rgb/*.jpg"),
                 _glob(root, f"{base}/right/rgb/*.jpg"), _glob(root, f"{base}/left/disparity/*.png"),
                 decode_rgb_disparity)


def tartanair(root):
    """TartanAir: ``*/*/*/*/image_left/*.png``, ``image_right``, ``depth_left/*.npy``."""
    _check_root("tartanair", root)
    base = "*/*/*/*"
    return _pair("tartanair", root, _glob(root, f"{base}/image_left/*.png"),
                 _glob(root, f"{base}/image_right/*.png"), _glob(root, f"{base}/depth_left/*.npy"),
                 decode_tartanair)


def crestereo(root):
    """CREStereo: ``*/*_left.jpg``, ``*/*_right.jpg``, ``*/*_left.disp.png``."""
    _check_root("crestereo", root)
    return _pair("crestereo", root, _glob(root, "*/*_left.jpg"), _glob(root, "*/*_right.jpg"),
                 _glob(root, "*/*_left.disp.png"), decode_crestereo)


@functools.lru_cache(maxsize=None)
def _camera_fx(folder):
    with open(os.path.join(folder, "_camera_settings.json")) as f:
        return float(json.load(f)["camera_settings"][0]["intrinsic_settings"]["fx"])


def falling_things(root):
    """Falling Things: recursive ``*.left.jpg``, ``*.right.jpg``, ``*.left.depth.png``;
    fx from ``_camera_settings.json`` in each image's folder."""
    _check_root("falling_things", root)
    lefts = _glob(root, "**/*.left.jpg", True)
    samples = _pair("falling_things", root, lefts, _glob(root, "**/*.right.jpg", True),
                    _glob(root, "**/*.left.depth.png", True), None)
    return [Sample(s.left, s.right, s.disp,
                   functools.partial(decode_falling_things, fx=_camera_fx(os.path.dirname(s.disp))))
            for s in samples]


def vkitti2(root):
    """Virtual KITTI 2: ``Scene*/<variation>/frames/rgb/Camera_{0,1}/rgb_*.jpg`` and
    ``frames/depth/Camera_0/depth_*.png`` (rgb and depth archives unpacked into one root)."""
    _check_root("vkitti2", root)
    base = "Scene*/*/frames"
    return _pair("vkitti2", root, _glob(root, f"{base}/rgb/Camera_0/rgb_*.jpg"),
                 _glob(root, f"{base}/rgb/Camera_1/rgb_*.jpg"),
                 _glob(root, f"{base}/depth/Camera_0/depth_*.png"), decode_vkitti2)


def kitti(root, year="2015"):
    """KITTI training pairs with ``disp_occ`` GT (sparse); year '2012', '2015' or 'all'."""
    _check_root("kitti", root)
    layouts = {"2012": ("colored_0", "colored_1", "disp_occ"), "2015": ("image_2", "image_3", "disp_occ_0")}
    if year not in ("2012", "2015", "all"):
        raise ValueError(f"kitti: year must be '2012', '2015' or 'all', got {year!r}")
    out = []
    for y in (["2012", "2015"] if year == "all" else [year]):
        l, r, d = layouts[y]
        base = os.path.join(y, "training")
        out += _pair(f"kitti {y}", root, _glob(root, f"{base}/{l}/*_10.png"), _glob(root, f"{base}/{r}/*_10.png"),
                     _glob(root, f"{base}/{d}/*_10.png"), decode_kitti, sparse=True)
    return out


READERS = {
    "sceneflow": sceneflow,
    "foundation_stereo": foundation_stereo,
    "tartanair": tartanair,
    "crestereo": crestereo,
    "falling_things": falling_things,
    "vkitti2": vkitti2,
    "kitti": kitti,
}

# (dataset, repetition weight) in the order of the original configs
MIXES = {
    "sceneflow": [("sceneflow", 1)],
    "unlimited": [("foundation_stereo", 1), ("tartanair", 1), ("crestereo", 2),
                  ("falling_things", 3), ("sceneflow", 5)],
}


def build_mix(config_name, roots):
    """Concatenate the datasets of a mix, each list replicated by its weight.

    config_name: a key of :data:`MIXES` or a list of (dataset, weight).
    roots: dict dataset name -> root folder. Returns a list of :class:`Sample`.
    """
    mix = MIXES[config_name] if isinstance(config_name, str) else list(config_name)
    out = []
    for name, weight in mix:
        if name not in READERS:
            raise KeyError(f"unknown dataset {name!r} (known: {', '.join(READERS)})")
        if roots.get(name) is None:
            raise FileNotFoundError(f"{name}: no root given for this dataset (roots[{name!r}])")
        out += READERS[name](roots[name]) * int(weight)
    return out
