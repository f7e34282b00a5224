"""Outputs of the commands: the files planned per pair, refused when one would
replace an input, a writability probe before any work, and the writers."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path, PurePath
from typing import Sequence

import numpy as np

from .. import colormap, fileio, geometry
from .errors import PROG, CLIError

FORMATS = ("pfm", "png16", "npy")


def _file_id(p: Path):
    try:
        st = p.stat()
    except OSError:
        return None
    return st.st_dev, st.st_ino


def check_outputs(outputs: Sequence[Path], inputs: Sequence[Path], patterns: Sequence[str] = ()) -> None:
    """Refuse (CLIError) an output that is an input (same resolved path, or the same
    file through a link), lies in a folder that holds inputs (a later listing of that
    folder would read it back), matches an input glob pattern, or repeats another output."""
    by_path = {}
    by_id = {}
    dirs = {}
    for p in inputs:
        r = Path(p).resolve()
        by_path[r] = p
        dirs.setdefault(r.parent, p)
        fid = _file_id(r)
        if fid is not None:
            by_id[fid] = p
    dir_ids = {_file_id(d): p for d, p in dirs.items()}
    dir_ids.pop(None, None)
    abs_patterns = [os.path.abspath(x) for x in patterns]
    seen: dict[Path, Path] = {}
    resolved = [(o, Path(o).resolve()) for o in outputs]
    for o, r in resolved:
        hit = by_path.get(r) or by_id.get(_file_id(r))
        if hit is not None:
            raise CLIError(f"output {o} would overwrite the input {hit}; choose another --out")
        if r in seen:
            raise CLIError(f"two outputs would be written to the same file {o}")
        seen[r] = o
    checked_dirs: set[Path] = set()
    for o, r in resolved:
        if r.parent not in checked_dirs:
            checked_dirs.add(r.parent)
            hit = dirs.get(r.parent) or dir_ids.get(_file_id(r.parent))
            if hit is not None:
                raise CLIError(f"output folder {r.parent} holds input files (e.g. {hit}): outputs written there "
                               "would mix with the inputs and be read as inputs; choose another --out")
        for pat in abs_patterns:
            if PurePath(str(r)).match(pat) or PurePath(os.path.abspath(o)).match(pat):
                raise CLIError(f"output {o} matches the input pattern {pat}: a later run would read it as an "
                               "input; choose another --out")


def check_writable(out: Path) -> None:
    """Refuse an output folder that cannot be created or written, before any work.

    Creates what is missing, writes and removes a probe file, and removes the
    folders it created, so nothing is left behind."""
    if out.exists() and not out.is_dir():
        raise CLIError("output path exists and is not a folder", out)
    missing = []
    d = out
    while not d.exists() and d != d.parent:
        missing.append(d)
        d = d.parent
    if d.exists() and not d.is_dir():
        raise CLIError("output path lies below a file, not a folder", d)
    created = []
    try:
        for m in reversed(missing):
            m.mkdir()
            created.append(m)
        fd, probe = tempfile.mkstemp(dir=out, prefix=".ps_jax_probe.", suffix=".tmp")
        os.close(fd)
        os.unlink(probe)
    except OSError as e:
        raise CLIError(f"output folder cannot be written: {e.strerror or e}", out) from None
    finally:
        for m in reversed(created):
            try:
                m.rmdir()
            except OSError:
                pass


def parse_formats(text: str) -> list[str]:
    if text.strip().lower() == "none":
        return []
    fmts = [f.strip().lower() for f in text.split(",") if f.strip()]
    for f in fmts:
        if f not in FORMATS:
            raise CLIError(f"unknown format {f!r}; use any of {', '.join(FORMATS)} or none")
    return list(dict.fromkeys(fmts))


def planned_outputs(out: Path, name: str, formats: Sequence[str], color: str, with_gt: bool) -> list[Path]:
    """The files :func:`write_outputs` writes for one pair, in that order."""
    targets = {"pfm": out / f"{name}.pfm", "png16": out / f"{name}_disp16.png", "npy": out / f"{name}.npy"}
    paths = [targets[f] for f in formats]
    if color != "none":
        paths.append(out / f"{name}_color.png")
    if with_gt:
        paths.append(out / f"{name}_error.png")
    return paths


def write_outputs(
    out: Path, name: str, disp: np.ndarray, formats: Sequence[str], color: str,
    gt: tuple[np.ndarray, np.ndarray] | None = None, threshold: float = 3.0, max_disp: float | None = None,
    vmin: float | None = None, vmax: float | None = None, colorbar: bool = False,
) -> list[Path]:
    """Write the requested files for one prediction ``disp [H, W]``; return their paths.

    The colour range is ``vmin``/``vmax`` where given, else the ground truth's range
    (with ``gt``) or the 1st-99th percentile of the prediction (colormap.color_range)."""
    paths = planned_outputs(out, name, formats, color, gt is not None)
    writers = {"pfm": fileio.write_pfm, "png16": fileio.write_kitti_png, "npy": fileio.write_npy}
    for f, p in zip(formats, paths):
        writers[f](p, disp)
    k = len(formats)
    if color != "none":
        lo, hi = colormap.color_range(disp, vmin, vmax, gt)
        pic = fileio.colorize(disp, cmap=color, vmin=lo, vmax=hi)
        fileio.write_png(paths[k], colormap.with_colorbar(pic, lo, hi, color) if colorbar else pic)
        k += 1
    if gt is not None:
        fileio.write_png(paths[k], fileio.error_map(disp, gt[0], gt[1], threshold, max_disp=max_disp))
    return paths


def depth_formats(args) -> list[str]:
    text = args.depth_format
    if text is None:
        return ["npy"] if (args.depth or args.intrinsics) else []
    fmts = [f.strip().lower() for f in text.split(",") if f.strip()]
    for f in fmts:
        if f not in geometry.DEPTH_FORMATS:
            raise CLIError(f"unknown depth format {f!r}; use any of {', '.join(geometry.DEPTH_FORMATS)}")
    return list(dict.fromkeys(fmts))


def extra_outputs(out: Path, name: str, args, depth_fmts: Sequence[str], geo: bool, with_gt: bool) -> dict:
    """Depth, point-cloud and picture files of one pair beyond :func:`planned_outputs`."""
    names = {"npy": f"{name}_depth.npy", "pfm": f"{name}_depth.pfm", "png16": f"{name}_depth16.png"}
    extra = {}
    if geo:
        extra.update({f"depth_{f}": out / names[f] for f in depth_fmts})
        if args.ply:
            extra["ply"] = out / f"{name}.ply"
    if with_gt and args.log_error:
        extra["log_error"] = out / f"{name}_error_log.png"
    if args.side_by_side:
        extra["side"] = out / f"{name}_side.png"
    return extra


def write_extras(extra: dict, disp, left, gt, calib, args, color: str, bar) -> int:
    written = 0
    if calib is not None:
        depth = geometry.depth_from_disparity(disp, calib)
        for key, path in extra.items():
            if key.startswith("depth_"):
                over = geometry.write_depth(path, depth, key[len("depth_"):])
                written += 1
                if over:
                    bar.print(f"{PROG}: warning: {over} pixels beyond 65.535 m written as 0 (no depth) in {path}")
        if "ply" in extra:
            xyz, rgb = geometry.point_cloud(depth, left, calib, args.max_depth, args.ply_stride)
            geometry.write_ply(extra["ply"], xyz, rgb)
            written += 1
    if "log_error" in extra:
        fileio.write_png(extra["log_error"], colormap.kitti_error_map(disp, gt[0], gt[1]))
        written += 1
    if "side" in extra:
        lo, hi = colormap.color_range(disp, args.vmin, args.vmax, gt)
        panels = [left, fileio.colorize(disp, cmap=color if color != "none" else "jet", vmin=lo, vmax=hi)]
        if gt is not None:
            panels.append(colormap.kitti_error_map(disp, gt[0], gt[1]))
        fileio.write_png(extra["side"], colormap.side_by_side(*panels))
        written += 1
    return written
