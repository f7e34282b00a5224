"""Input discovery of ``ps-jax infer``: the pairs named on the command line (files,
folders, globs, Middlebury scenes, KITTI trees), their ground truth and
calibration, each pair read in full before the model loads."""

from __future__ import annotations

import glob
import math
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from .. import fileio, geometry
from .errors import PROG, CLIError

IMAGE_EXTS = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".ppm", ".pgm", ".webp"}


@dataclass
class Pair:
    name: str
    left: Path
    right: Path
    gt: Path | None = None
    auto_gt: bool = False  # found beside the images (not named by --gt)


def _list_images(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_EXTS)


def _expand(spec: str, what: str) -> list[Path]:
    p = Path(spec)
    if p.is_dir():
        files = _list_images(p)
        if not files:
            raise CLIError(f"no {what} images in folder", p)
        return files
    if p.is_file():
        return [p]
    if glob.has_magic(spec):
        files = sorted(Path(f) for f in glob.glob(spec) if Path(f).is_file())
        if not files:
            raise CLIError(f"no {what} files match the pattern", spec)
        return files
    raise CLIError(f"{what} input not found", p)


def _need_file(p: Path, what: str) -> Path:
    if not p.is_file():
        raise CLIError(f"{what} not found", p)
    return p


def _kitti_pairs(d: Path) -> list[Pair] | None:
    for lname, rname in (("image_2", "image_3"), ("colored_0", "colored_1")):
        if (d / lname).is_dir():
            if not (d / rname).is_dir():
                raise CLIError(f"{lname}/ has no matching {rname}/ folder", d / rname)
            lefts = _list_images(d / lname)
            if not lefts:
                raise CLIError("no images in folder", d / lname)
            pairs = []
            for lp in lefts:
                rp = d / rname / lp.name
                if not rp.is_file():
                    raise CLIError("right image missing for left image " + lp.name, rp)
                pairs.append(Pair(lp.stem, lp, rp))
            # KITTI ground truth of the left view, where the tree has it
            gt_dir = next((d / g for g in ("disp_occ_0", "disp_occ") if (d / g).is_dir()), None)
            for pair in pairs if gt_dir is not None else ():
                g = gt_dir / pair.left.name
                if g.is_file():
                    pair.gt, pair.auto_gt = g, True
            return pairs
    return None


def _scene_pair(d: Path) -> Pair:
    pair = Pair(d.name, d / "im0.png", _need_file(d / "im1.png", "right image im1.png"))
    gt = d / "disp0GT.pfm"
    if gt.is_file():
        pair.gt, pair.auto_gt = gt, True
    return pair


def _unique_names(pairs: list[Pair]) -> None:
    names = [p.name for p in pairs]
    if len(set(names)) == len(names):
        return
    # same stems in different folders: name by the path below the common parent
    common = Path(os.path.commonpath([str(p.left.resolve().parent) for p in pairs]))
    for p in pairs:
        rel = p.left.resolve().relative_to(common).with_suffix("")
        p.name = "_".join(rel.parts)
    names = [p.name for p in pairs]
    if len(set(names)) != len(names):
        dup = next(n for n in names if names.count(n) > 1)
        raise CLIError(f"several inputs give the output name {dup!r}")


def resolve_pairs(inputs: Sequence[str]) -> list[Pair]:
    """Turn the positional inputs into named left/right pairs.

    Accepts ``LEFT RIGHT`` files, two folders or glob patterns (paired in
    sorted order), or one folder that is an ``im0.png/im1.png`` scene, holds
    such scenes, or is a KITTI folder with ``image_2/image_3`` (or
    ``colored_0/colored_1``).
    """
    if len(inputs) == 1:
        d = Path(inputs[0])
        if not d.exists():
            raise CLIError("input not found", d)
        if not d.is_dir():
            raise CLIError("a single input must be a folder (scenes with im0.png/im1.png or KITTI image_2/image_3); "
                           "give LEFT RIGHT for two files", d)
        if (d / "im0.png").is_file():
            pairs = [_scene_pair(d)]
        else:
            pairs = _kitti_pairs(d)
            if pairs is None:
                scenes = sorted(x for x in d.iterdir() if (x / "im0.png").is_file())
                if not scenes:
                    raise CLIError("no im0.png/im1.png scenes and no image_2/image_3 folders", d)
                pairs = [_scene_pair(s) for s in scenes]
    elif len(inputs) == 2:
        lefts, rights = _expand(inputs[0], "left"), _expand(inputs[1], "right")
        if len(lefts) != len(rights):
            raise CLIError(f"{len(lefts)} left images but {len(rights)} right images", inputs[1])
        pairs = [
            Pair(lp.parent.name if lp.stem == "im0" and lp.parent.name else lp.stem, lp, rp)
            for lp, rp in zip(lefts, rights)
        ]
    else:
        raise CLIError(f"expected LEFT RIGHT or one folder, got {len(inputs)} inputs")
    _unique_names(pairs)
    return pairs


def attach_gt(pairs: list[Pair], spec: str) -> None:
    p = Path(spec)
    if len(pairs) == 1 and not p.is_dir() and not glob.has_magic(spec):
        pairs[0].gt, pairs[0].auto_gt = _need_file(p, "ground truth"), False
        return
    if p.is_dir():
        files = sorted(f for f in p.iterdir() if f.is_file() and f.suffix.lower() in (".pfm", ".png", ".npy"))
    else:
        files = sorted(Path(f) for f in glob.glob(spec) if Path(f).is_file())
    if not files:
        raise CLIError("no ground-truth files (.pfm, .png, .npy) found", spec)
    by_key: dict[str, Path] = {}
    for f in files:
        for key in _gt_keys(f):
            if key in by_key and by_key[key] != f:
                raise CLIError(f"ground-truth files {by_key[key].name} and {f.name} both match the name {key!r}",
                               spec)
            by_key[key] = f
    for pair in pairs:
        keys = (pair.name, pair.left.stem, pair.left.parent.name)
        match = next((by_key[k] for k in keys if k in by_key), None)
        if match is None:
            raise CLIError(f"no ground-truth file named after the pair {pair.name!r} (looked for "
                           f"{pair.name}.pfm/.png/.npy)", spec)
        pair.gt, pair.auto_gt = match, False


_GT_SUFFIXES = ("_disp0GT", "_disp0", "_disp", "_gt", "_GT", "-gt")


def _gt_keys(f: Path) -> list[str]:
    """Names a ground-truth file can be matched by: its stem, the stem without a common
    suffix such as ``_gt``, and its folder for Middlebury's ``<scene>/disp0GT.pfm``."""
    keys = [f.stem]
    keys += [f.stem[: -len(x)] for x in _GT_SUFFIXES if f.stem.endswith(x) and len(f.stem) > len(x)]
    if f.stem in ("disp0GT", "disp0"):
        keys.append(f.parent.name)
    return keys


def read_pair(pair: Pair, max_pixels: int | None = fileio.MAX_PIXELS) -> tuple[np.ndarray, np.ndarray]:
    left = fileio.read_image(pair.left, max_pixels=max_pixels)
    right = fileio.read_image(pair.right, max_pixels=max_pixels)
    if left.shape != right.shape:
        raise CLIError(
            f"left image is {left.shape[1]}x{left.shape[0]} but right image is {right.shape[1]}x{right.shape[0]}",
            pair.right,
        )
    return left, right


def read_inputs(pair: Pair, max_pixels: int | None = fileio.MAX_PIXELS
                 ) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray] | None]:
    left, right = read_pair(pair, max_pixels)
    if pair.gt is None:
        return left, right, None
    gt = fileio.read_disparity(pair.gt, max_pixels=max_pixels)
    if gt[0].shape != left.shape[:2]:
        raise CLIError(
            f"ground truth is {gt[0].shape[1]}x{gt[0].shape[0]} but the images are "
            f"{left.shape[1]}x{left.shape[0]}", pair.gt,
        )
    return left, right, gt


def check_range(left: np.ndarray, where, strict: bool) -> None:
    # images are 8-bit here; values all <= 1 mean 0..1 data stored as bytes (a black picture)
    if left.size and int(left.max()) <= 1:
        msg = f"image values are all 0 or 1: expected RGB 0..255 (0..1 data saved as 8-bit?) ({where})"
        if strict:
            raise CLIError(msg)
        print(f"{PROG}: warning: {msg}", file=sys.stderr)


_SIZE_UNITS = {"": 1, "K": 2 ** 10, "M": 2 ** 20, "G": 2 ** 30, "T": 2 ** 40}


def parse_bytes(text: str) -> int:
    """'8G', '512M', '1.5T' or a plain byte count -> bytes."""
    t = str(text).strip().upper().removesuffix("IB").removesuffix("B")
    unit = t[-1:] if t[-1:] in _SIZE_UNITS and t[-1:] else ""
    try:
        value = float(t[: len(t) - len(unit)])
    except ValueError:
        raise CLIError(f"--max-memory {text!r}: use a size such as 8G, 512M or a byte count") from None
    if not math.isfinite(value) or value <= 0:
        raise CLIError(f"--max-memory {text!r} must be positive")
    return int(value * _SIZE_UNITS[unit])


def pixel_cap(args) -> int | None:
    mp = args.max_megapixels
    if mp is None:
        return fileio.MAX_PIXELS
    if mp <= 0:
        raise CLIError("--max-megapixels must be positive")
    return int(mp * 1e6)


def calibrations(args, pairs: list[Pair], wanted: bool) -> dict[str, geometry.Calibration]:
    """Calibration of every pair (by name): ``--intrinsics`` (+ ``--baseline``) for all, or the
    Middlebury / KITTI file beside each left image. Refused before the model loads."""
    if not wanted:
        return {}
    try:
        if args.intrinsics:
            c = geometry.parse_intrinsics(args.intrinsics).with_baseline(args.baseline)
            if c.baseline is None:
                raise CLIError("--intrinsics gives no baseline: add --baseline B (metres)", args.intrinsics)
            return {pair.name: c for pair in pairs}
        calibs = {}
        for pair in pairs:
            f = geometry.find_calibration(pair.left)
            if f is None:
                raise CLIError("depth and point clouds need a calibration: no calib.txt or KITTI calibration "
                               "beside the images; give --intrinsics and --baseline", pair.left)
            calibs[pair.name] = geometry.read_calibration(f).with_baseline(args.baseline)
        return calibs
    except geometry.CalibrationError as e:
        raise CLIError(e.problem, e.path or None) from None
