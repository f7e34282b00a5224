"""The dataset layer: file records, decoded samples and one error class, shared by
evaluation and training; the evaluation loaders (KITTI, Middlebury, ETH3D,
DrivingStereo, Booster).

An :class:`Entry` names one pair's files and how to decode its ground truth;
:func:`read_sample` reads it into a ``Sample(name, left, right, disp, valid)``
with ``left``/``right`` ``uint8 [H, W, 3]`` RGB and ``disp``/``valid``
``float32 [H, W]`` (``valid`` is 0/1); entries without ground truth give
``disp = valid = None``. Layouts that do not match and files that do not decode
raise :class:`DatasetError`. Each loader only reads files (no resizing);
reduced resolutions come from files that already exist at that size. The
training readers (``train/data/readers.py``) build on the same pieces.

The evaluation settings of each benchmark (mask, Bad threshold) are in
``protocol.py``.
"""

from __future__ import annotations

import functools
import glob
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterator, NamedTuple

import numpy as np

from . import fileio

__all__ = [
    "Sample",
    "Entry",
    "StereoDataset",
    "DatasetError",
    "read_sample",
    "glob_sorted",
    "kitti",
    "middlebury",
    "eth3d",
    "driving_stereo",
    "booster",
    "MIDDEVAL3_RESOLUTIONS",
    "DRIVINGSTEREO_WEATHERS",
]


class DatasetError(ValueError):
    """A dataset folder that does not match the expected layout.

    Attributes
    ----------
    problem : str
        What is wrong.
    path : str
        The root or file concerned.
    """

    def __init__(self, problem: str, path: str | os.PathLike):
        self.problem = problem
        self.path = str(path)
        super().__init__(f"{problem} ({self.path})")


class Sample(NamedTuple):
    """One stereo pair with its ground truth (``disp``/``valid`` None without GT)."""

    name: str
    left: np.ndarray
    right: np.ndarray
    disp: np.ndarray | None
    valid: np.ndarray | None


@dataclass(frozen=True)
class Entry:
    """Files of one sample; ``gt``/``mask`` None where the split has no GT.

    ``read_gt(entry) -> (disp, valid)`` (``[H, W]`` each) decodes the ground truth;
    ``sparse`` (KITTI) and ``dilate`` (Scene Flow Driving) tell the training
    augmentation how to treat it.
    """

    name: str
    left: Path
    right: Path
    gt: Path | None = None
    mask: Path | None = None
    read_gt: "GTReader | None" = field(default=None, repr=False)
    sparse: bool = False
    dilate: bool = False


# A GT reader: entry -> (disp [H,W], valid [H,W]).
GTReader = Callable[[Entry], "tuple[np.ndarray, np.ndarray]"]


def read_sample(e: Entry, max_pixels: int | None = fileio.MAX_PIXELS) -> Sample:
    """Read the images and ground truth of ``e`` (sizes checked against each other)."""
    left = fileio.read_image(e.left, max_pixels=max_pixels)
    right = fileio.read_image(e.right, max_pixels=max_pixels)
    if left.shape != right.shape:
        raise DatasetError(
            f"left {left.shape[1]}x{left.shape[0]} and right {right.shape[1]}x{right.shape[0]} "
            "images differ in size",
            e.right,
        )
    if e.gt is None or e.read_gt is None:
        return Sample(e.name, left, right, None, None)
    disp, valid = e.read_gt(e)
    if disp.shape != left.shape[:2]:
        raise DatasetError(
            f"ground truth is {disp.shape[1]}x{disp.shape[0]} but the image is "
            f"{left.shape[1]}x{left.shape[0]}",
            e.gt,
        )
    return Sample(e.name, left, right, np.asarray(disp, np.float32), np.asarray(valid, np.float32))


@dataclass
class StereoDataset:
    """A benchmark's list of entries; indexing reads files (:func:`read_sample`),
    iteration yields :class:`Sample` in entry order."""

    name: str
    root: Path
    entries: list[Entry]
    max_pixels: int | None = fileio.MAX_PIXELS  # images declaring more pixels are refused before decoding

    def __len__(self) -> int:
        return len(self.entries)

    def __getitem__(self, i: int) -> Sample:
        return read_sample(self.entries[i], self.max_pixels)

    def __iter__(self) -> Iterator[Sample]:
        for i in range(len(self)):
            yield self[i]


# ---------------------------------------------------------------------------
# helpers


def glob_sorted(root: str | os.PathLike, pattern: str, recursive: bool = False) -> list[Path]:
    """The files matching ``pattern`` below ``root``, sorted (the root taken literally)."""
    # glob.escape keeps a root with [ ] * ? in its name literal
    return sorted(Path(p) for p in glob.glob(os.path.join(glob.escape(str(root)), pattern), recursive=recursive))


def _require(root: Path, pattern: str, files: list[Path]) -> list[Path]:
    if not root.is_dir():
        raise DatasetError(f"dataset root does not exist or is not a folder (looked for {pattern})", root)
    if not files:
        raise DatasetError(f"no files match {pattern}", root)
    return files


def _check_counts(root: Path, **lists: list[Path]) -> None:
    counts = {k: len(v) for k, v in lists.items()}
    if len(set(counts.values())) > 1:
        detail = ", ".join(f"{k}: {n}" for k, n in counts.items())
        raise DatasetError(f"file counts do not match ({detail})", root)


def _check_keys(root: Path, what: str, a: list[str], b: list[str]) -> None:
    for x, y in zip(a, b):
        if x != y:
            raise DatasetError(f"sorted {what} lists do not pair up: {x!r} vs {y!r}", root)


def _check_mask_choice(mask: str) -> str:
    if mask not in ("all", "noc"):
        raise ValueError(f"mask must be 'all' or 'noc', got {mask!r}")
    return mask


def _middlebury_valid(mask_path: Path, disp: np.ndarray, mask: str) -> np.ndarray:
    m = fileio.read_mask(mask_path)
    if m.shape != disp.shape:
        raise DatasetError(
            f"mask is {m.shape[1]}x{m.shape[0]} but the disparity is {disp.shape[1]}x{disp.shape[0]}",
            mask_path,
        )
    if m.dtype != np.uint8:
        # the codes 255 / 128 / 0 are 8-bit values; a 16-bit mask would mark nothing non-occluded
        raise DatasetError(f"expected an 8-bit mask (255 non-occluded, 128 occluded, 0 no GT), got {m.dtype}",
                           mask_path)
    # 255 = non-occluded, 128 = occluded, 0 = no GT; +inf GT is unknown in both settings
    keep = (m == 255) if mask == "noc" else (m > 0)
    return (keep & np.isfinite(disp)).astype(np.float32)


def _read_pfm_masked(mask: str, e: Entry) -> tuple[np.ndarray, np.ndarray]:
    disp = fileio.read_pfm(e.gt)
    if disp.ndim != 2:
        raise DatasetError("expected a single-channel PFM disparity", e.gt)
    if e.mask is None or not e.mask.is_file():
        raise DatasetError("mask0nocc.png is missing next to the disparity", e.mask or e.gt)
    return disp, _middlebury_valid(e.mask, disp, mask)


def _pfm_with_mask(mask: str) -> GTReader:
    # partials of module-level functions: entries pickle into loader worker processes
    return functools.partial(_read_pfm_masked, mask)


def _read_png16(scale: float, e: Entry) -> tuple[np.ndarray, np.ndarray]:
    return fileio.read_kitti_png(e.gt, scale=scale)


def _png16(scale: float) -> GTReader:
    return functools.partial(_read_png16, scale)


def _scene_entries(root: Path, names, left, right, gt_pattern: str | None, mask: str) -> list[Entry]:
    """Entries of scene folders (Middlebury, ETH3D): ``<scene>/<gt>.pfm`` with
    ``mask0nocc.png`` beside it where ``gt_pattern`` is set, else no ground truth."""
    if gt_pattern is None:
        _check_counts(root, left=left, right=right)
        return [Entry(n, l, r) for n, l, r in zip(names, left, right)]
    gts = glob_sorted(root, gt_pattern)
    _check_counts(root, left=left, right=right, disparity=gts)
    _check_keys(root, "left/disparity", names, [p.parent.name for p in gts])
    return [Entry(n, l, r, g, g.parent / "mask0nocc.png", _pfm_with_mask(mask))
            for n, l, r, g in zip(names, left, right, gts)]


# ---------------------------------------------------------------------------
# loaders


def kitti(root: str | os.PathLike, year: str = "2015", split: str = "training", mask: str = "all") -> StereoDataset:
    """KITTI 2012 or 2015.

    Layout under ``root``: ``2012/<split>/colored_0|colored_1/*_10.png`` with GT
    ``2012/training/disp_occ|disp_noc/*_10.png``; ``2015/<split>/image_2|image_3``
    with GT ``disp_occ_0|disp_noc_0``. GT is uint16 / 256, valid where > 0.
    ``split="testing"`` has no GT. Names are the frame ids (``000000``).
    """
    root = Path(root)
    _check_mask_choice(mask)
    if year == "2012":
        cams, gt_dir = ("colored_0", "colored_1"), ("disp_occ" if mask == "all" else "disp_noc")
    elif year == "2015":
        cams, gt_dir = ("image_2", "image_3"), ("disp_occ_0" if mask == "all" else "disp_noc_0")
    else:
        raise ValueError(f"KITTI year must be '2012' or '2015', got {year!r}")
    lp = f"{year}/{split}/{cams[0]}/*_10.png"
    rp = f"{year}/{split}/{cams[1]}/*_10.png"
    left = _require(root, lp, glob_sorted(root, lp))
    right = glob_sorted(root, rp)
    names = [p.name[: -len("_10.png")] for p in left]
    has_gt = split == "training"
    if has_gt:
        gp = f"{year}/{split}/{gt_dir}/*_10.png"
        gts = _require(root, gp, glob_sorted(root, gp))
        _check_counts(root, left=left, right=right, disparity=gts)
        _check_keys(root, "left/disparity", [p.name for p in left], [p.name for p in gts])
    else:
        _check_counts(root, left=left, right=right)
        gts = [None] * len(left)
    _check_keys(root, "left/right", [p.name for p in left], [p.name for p in right])
    reader = _png16(256.0) if has_gt else None
    entries = [Entry(n, l, r, g, read_gt=reader) for n, l, r, g in zip(names, left, right, gts)]
    return StereoDataset(f"KITTI{year}", root, entries)


def middlebury(
    root: str | os.PathLike,
    year: str = "MiddEval3",
    resolution: str = "H",
    split: str = "training",
    mask: str = "noc",
) -> StereoDataset:
    """Middlebury MiddEval3 (F/H/Q) or Middlebury 2021.

    MiddEval3: ``MiddEval3/<split><res>/<Scene>/im0.png, im1.png, disp0GT.pfm,
    mask0nocc.png``. 2021: ``2021/data/<scene>/im0.png, im1.png, disp0.pfm,
    mask0nocc.png`` (the masks are distributed separately). ``mask="noc"``:
    mask == 255, ``"all"``: mask > 0; +inf GT is never valid. MiddEval3
    ``split="test"`` has no GT. Names are the scene folder names.
    """
    root = Path(root)
    _check_mask_choice(mask)
    if year == "MiddEval3":
        if resolution not in MIDDEVAL3_RESOLUTIONS:
            raise ValueError(f"MiddEval3 resolution must be F, H or Q, got {resolution!r}")
        base, gt_name = f"MiddEval3/{split}{resolution}", "disp0GT.pfm"
        has_gt = split == "training"
    elif year == "2021":
        base, gt_name, has_gt = "2021/data", "disp0.pfm", True
    else:
        raise ValueError(f"Middlebury year must be 'MiddEval3' or '2021', got {year!r}")
    lp, rp, gp = f"{base}/*/im0.png", f"{base}/*/im1.png", f"{base}/*/{gt_name}"
    left = _require(root, lp, glob_sorted(root, lp))
    right = glob_sorted(root, rp)
    names = [p.parent.name for p in left]
    _check_keys(root, "left/right", names, [p.parent.name for p in right])
    entries = _scene_entries(root, names, left, right, gp if has_gt else None, mask)
    label = f"Middlebury{year}{resolution if year == 'MiddEval3' else ''}"
    return StereoDataset(label, root, entries)


def eth3d(root: str | os.PathLike, split: str = "training", mask: str = "noc") -> StereoDataset:
    """ETH3D low-res two-view.

    Layout: ``two_view_<split>/<scene>/im0.png, im1.png``; GT in
    ``two_view_training_gt/<scene>/disp0GT.pfm`` and ``mask0nocc.png``
    (same mask codes as Middlebury). ``split="test"`` has no GT.
    Names are the scene folder names.
    """
    root = Path(root)
    _check_mask_choice(mask)
    lp, rp = f"two_view_{split}/*/im0.png", f"two_view_{split}/*/im1.png"
    left = _require(root, lp, glob_sorted(root, lp))
    right = glob_sorted(root, rp)
    names = [p.parent.name for p in left]
    _check_keys(root, "left/right", names, [p.parent.name for p in right])
    gp = "two_view_training_gt/*/disp0GT.pfm" if split == "training" else None
    entries = _scene_entries(root, names, left, right, gp, mask)
    return StereoDataset("ETH3D", root, entries)


MIDDEVAL3_RESOLUTIONS = ("F", "H", "Q")  # full, half, quarter
DRIVINGSTEREO_WEATHERS = ("cloudy", "foggy", "rainy", "sunny")


def driving_stereo(root: str | os.PathLike, weather: str = "cloudy", resolution: str = "H") -> StereoDataset:
    """DrivingStereo weather subsets.

    Layout: ``<weather>/left-image-<size>-size/*.jpg``, ``right-image-...``,
    ``disparity-map-<size>-size/*.png`` with ``<size>`` ``half`` (``"H"``,
    uint16 / 256) or ``full`` (``"F"``, uint16 / 128); the divisor follows
    ``resolution``, never the path text. Valid where > 0. Names are file stems.
    """
    root = Path(root)
    if weather not in DRIVINGSTEREO_WEATHERS:
        raise ValueError(f"DrivingStereo weather must be one of {DRIVINGSTEREO_WEATHERS}, got {weather!r}")
    sizes = {"H": ("half", 256.0), "F": ("full", 128.0)}
    if resolution not in sizes:
        raise ValueError(f"DrivingStereo resolution must be 'H' or 'F', got {resolution!r}")
    size, scale = sizes[resolution]
    lp = f"{weather}/left-image-{size}-size/*.jpg"
    rp = f"{weather}/right-image-{size}-size/*.jpg"
    gp = f"{weather}/disparity-map-{size}-size/*.png"
    left = _require(root, lp, glob_sorted(root, lp))
    right, gts = glob_sorted(root, rp), glob_sorted(root, gp)
    _check_counts(root, left=left, right=right, disparity=gts)
    names = [p.stem for p in left]
    _check_keys(root, "left/right", names, [p.stem for p in right])
    _check_keys(root, "left/disparity", names, [p.stem for p in gts])
    entries = [Entry(n, l, r, g, read_gt=_png16(scale)) for n, l, r, g in zip(names, left, right, gts)]
    return StereoDataset(f"DrivingStereo{weather.capitalize()}", root, entries)


def _booster_gt(e: Entry) -> tuple[np.ndarray, np.ndarray]:
    disp, _ = fileio.read_disparity(e.gt)
    if e.mask is None or not e.mask.is_file():
        raise DatasetError("mask_00.png is missing next to disp_00.npy", e.mask or e.gt)
    m = fileio.read_mask(e.mask)
    if m.shape != disp.shape:
        raise DatasetError(
            f"mask is {m.shape[1]}x{m.shape[0]} but the disparity is {disp.shape[1]}x{disp.shape[0]}", e.mask
        )
    # validity comes from the mask only, as in the original protocol
    return disp, (m > 0).astype(np.float32)


def booster(root: str | os.PathLike, split: str = "train", light: str = "balanced") -> StereoDataset:
    """Booster at whatever resolution lives under ``root`` (quarter for BoosterQ).

    Layout: ``<split>/<light>/<scene>/camera_00/*.png`` (left),
    ``camera_02/*.png`` (right), one ``disp_00.npy`` and ``mask_00.png`` per
    scene shared by all its image pairs; valid where mask > 0.
    Names are ``<scene>/<image stem>``.
    """
    root = Path(root)
    lp = f"{split}/{light}/*/camera_00/*.png"
    rp = f"{split}/{light}/*/camera_02/*.png"
    left = _require(root, lp, glob_sorted(root, lp))
    right = glob_sorted(root, rp)
    _check_counts(root, left=left, right=right)
    names = [f"{p.parent.parent.name}/{p.stem}" for p in left]
    _check_keys(root, "left/right", names, [f"{p.parent.parent.name}/{p.stem}" for p in right])
    entries = []
    for n, l, r in zip(names, left, right):
        scene = l.parent.parent
        gt = scene / "disp_00.npy"
        if not gt.is_file():
            raise DatasetError("scene has no disp_00.npy", gt)
        entries.append(Entry(n, l, r, gt, scene / "mask_00.png", _booster_gt))
    return StereoDataset("Booster", root, entries)
