"""Training dataset readers and the mixes of the original recipe.

Each reader globs one dataset's native layout under its root and returns a
list of :class:`ps_jax.datasets.Entry` (file paths plus how to decode the
ground truth; the evaluation loaders' record). :class:`FileDataset` turns such
a list into a random-access dataset of decoded arrays. Left/right/GT lists come
from independently sorted globs and are paired by position, as in the original
code. A missing root, a layout that does not pair up and a file that does not
decode raise :class:`ps_jax.datasets.DatasetError`.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
from pathlib import Path

import cv2
import numpy as np

from ps_jax import datasets, fileio
from ps_jax.datasets import DatasetError, Entry, glob_sorted, read_sample

__all__ = [
    "load", "FileDataset", "READERS", "MIXES", "build_mix",
    "sceneflow", "foundation_stereo", "tartanair", "crestereo", "falling_things",
    "vkitti2", "kitti",
]

VKITTI2_FX = 725.0087
VKITTI2_BASELINE = 0.532725  # metres


def load(entry: Entry) -> dict:
    """Read an entry: left/right uint8 [H, W, 3] RGB, disp/valid float32 [H, W], flags."""
    s = read_sample(entry)
    return {"left": s.left, "right": s.right, "disp": s.disp, "valid": s.valid,
            "sparse": entry.sparse, "dilate": entry.dilate}


class FileDataset:
    """Random-access view of an entry list; ``ds[i]`` is ``load(entries[i])``.

    A file that is missing or does not decode raises :class:`DatasetError`
    naming the entry's files.
    """

    def __init__(self, entries):
        self.samples = list(entries)

    def __len__(self):
        return len(self.samples)

    def __getitem__(self, index):
        s = self.samples[index]
        try:
            return load(s)
        except (OSError, ValueError, cv2.error) as e:  # DatasetError and ImageReadError are ValueErrors
            raise DatasetError(str(e), f"left {s.left}, right {s.right}, disparity {s.gt}") from e


def _decode_path(decode, entry: Entry):
    """An entry's ground truth through a path decoder ``decode(path) -> (disp, valid)``."""
    return decode(entry.gt)


def _entry(left, right, disp, decode, sparse=False, dilate=False) -> Entry:
    left = Path(left)
    return Entry(left.stem, left, Path(right), Path(disp), read_gt=functools.partial(_decode_path, decode),
                 sparse=sparse, dilate=dilate)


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


# ---------------------------------------------------------------------------
# readers


def _check_root(name, root):
    if root is None or not os.path.isdir(root):
        raise DatasetError(f"{name}: dataset root is not a folder", root)


def _pair(name, root, lefts, rights, disps, decode, sparse=False):
    if not lefts:
        raise DatasetError(f"{name}: no images found", root)
    if not len(lefts) == len(rights) == len(disps):
        raise DatasetError(f"{name}: {len(lefts)} left, {len(rights)} right and {len(disps)} disparity files", root)
    return [_entry(l, r, d, decode, sparse) for l, r, d in zip(lefts, rights, disps)]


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
        for left in glob_sorted(root, pattern):
            # rewrite below the root only, so a root whose name holds "left" stays intact
            rel = os.path.relpath(left, root)
            right = os.path.join(root, rel.replace("left", "right"))
            disp = os.path.join(root, rel.replace("frames_finalpass", "disparity").replace(".png", ".pfm"))
            out.append(_entry(left, right, disp, decode_pfm, False, "mm_focallength" in rel))
    if not out:
        raise DatasetError("sceneflow: no frames_finalpass/TRAIN images found", root)
    return out


def foundation_stereo(root):
    """FoundationStereo: ``*/dataset/data/{left,right}/rgb/*.jpg``, ``left/disparity/*.png``."""
    _check_root("foundation_stereo", root)
    base = "*/dataset/data"
    return _pair("foundation_stereo", root, glob_sorted(root, f"{base}/left/rgb/*.jpg"),
                 glob_sorted(root, f"{base}/right/rgb/*.jpg"), glob_sorted(root, f"{base}/left/disparity/*.png"),
                 decode_rgb_disparity)


def tartanair(root):
    """TartanAir: ``*/*/*/*/image_left/*.png``, ``image_right``, ``depth_left/*.npy``."""
    _check_root("tartanair", root)
    base = "*/*/*/*"
    return _pair("tartanair", root, glob_sorted(root, f"{base}/image_left/*.png"),
                 glob_sorted(root, f"{base}/image_right/*.png"), glob_sorted(root, f"{base}/depth_left/*.npy"),
                 decode_tartanair)


def crestereo(root):
    """CREStereo: ``*/*_left.jpg``, ``*/*_right.jpg``, ``*/*_left.disp.png``."""
    _check_root("crestereo", root)
    return _pair("crestereo", root, glob_sorted(root, "*/*_left.jpg"), glob_sorted(root, "*/*_right.jpg"),
                 glob_sorted(root, "*/*_left.disp.png"), decode_crestereo)


@functools.lru_cache(maxsize=None)
def _camera_fx(folder):
    with open(os.path.join(folder, "_camera_settings.json")) as f:
        return float(json.load(f)["camera_settings"][0]["intrinsic_settings"]["fx"])


def falling_things(root):
    """Falling Things: recursive ``*.left.jpg``, ``*.right.jpg``, ``*.left.depth.png``;
    fx from ``_camera_settings.json`` in each image's folder."""
    _check_root("falling_things", root)
    lefts = glob_sorted(root, "**/*.left.jpg", True)
    samples = _pair("falling_things", root, lefts, glob_sorted(root, "**/*.right.jpg", True),
                    glob_sorted(root, "**/*.left.depth.png", True), None)
    return [_entry(s.left, s.right, s.gt, functools.partial(decode_falling_things, fx=_camera_fx(str(s.gt.parent))))
            for s in samples]


def vkitti2(root):
    """Virtual KITTI 2: ``Scene*/<variation>/frames/rgb/Camera_{0,1}/rgb_*.jpg`` and
    ``frames/depth/Camera_0/depth_*.png`` (rgb and depth archives unpacked into one root)."""
    _check_root("vkitti2", root)
    base = "Scene*/*/frames"
    return _pair("vkitti2", root, glob_sorted(root, f"{base}/rgb/Camera_0/rgb_*.jpg"),
                 glob_sorted(root, f"{base}/rgb/Camera_1/rgb_*.jpg"),
                 glob_sorted(root, f"{base}/depth/Camera_0/depth_*.png"), decode_vkitti2)


def kitti(root, year="2015"):
    """KITTI training pairs with ``disp_occ`` GT (sparse); year '2012', '2015' or 'all'.
    The evaluation loader's entries (``ps_jax.datasets.kitti``), marked sparse."""
    _check_root("kitti", root)
    if year not in ("2012", "2015", "all"):
        raise ValueError(f"kitti: year must be '2012', '2015' or 'all', got {year!r}")
    out = []
    for y in (["2012", "2015"] if year == "all" else [year]):
        out += [dataclasses.replace(e, sparse=True) for e in datasets.kitti(root, year=y, mask="all").entries]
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
    roots: dict dataset name -> root folder. Returns a list of :class:`Entry`.
    """
    mix = MIXES[config_name] if isinstance(config_name, str) else list(config_name)
    out = []
    for name, weight in mix:
        if name not in READERS:
            raise KeyError(f"unknown dataset {name!r} (known: {', '.join(READERS)})")
        if roots.get(name) is None:
            raise DatasetError(f"{name}: no root given for this dataset", f"roots[{name!r}]")
        out += READERS[name](roots[name]) * int(weight)
    return out
