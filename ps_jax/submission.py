"""Benchmark submission writers (KITTI, Middlebury v3, ETH3D two-view).

Each writer puts files in the folder layout its benchmark expects, under an
output folder; zipping is left to the user (or the benchmark's SDK). All
files are written atomically.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np

from . import fileio

__all__ = [
    "kitti_path",
    "write_kitti",
    "write_middlebury",
    "middlebury_paths",
    "eth3d_paths",
    "write_eth3d",
    "SubmissionWriter",
    "SUBMISSION_KINDS",
]

_METHOD_RE = re.compile(r"^[A-Za-z0-9]+$")
_SAFE_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")


def _check_name(name: str, what: str) -> str:
    # names become file names: refuse separators and hidden/parent names
    if not _SAFE_NAME_RE.match(name):
        raise ValueError(f"{what} {name!r} is not a plain file name")
    return name


def _check_disp(disp: np.ndarray) -> np.ndarray:
    d = np.asarray(disp, dtype=np.float32)
    if d.ndim != 2:
        raise ValueError(f"disparity must be [H,W], got shape {d.shape}")
    return d


def kitti_path(out_dir: str | os.PathLike, name: str) -> Path:
    """``<out_dir>/disp_0/<name>_10.png`` (``name`` with or without ``_10``)."""
    stem = name[:-3] if name.endswith("_10") else name
    return Path(out_dir) / "disp_0" / f"{_check_name(stem, 'KITTI frame')}_10.png"


def write_kitti(out_dir: str | os.PathLike, name: str, disp: np.ndarray) -> Path:
    """Write one KITTI 2012/2015 result: 16-bit PNG, ``round(d * 256)``, kept >= 1.

    Parameters
    ----------
    disp : np.ndarray
        ``[H, W]`` at the original image size.
    """
    path = kitti_path(out_dir, name)
    fileio.write_kitti_png(path, _check_disp(disp))
    return path


def middlebury_paths(out_dir: str | os.PathLike, scene: str, method: str = "PromptStereo",
                     split: str = "training", resolution: str = "H") -> tuple[Path, Path]:
    """``(<split><res>/<scene>/disp0<method>.pfm, .../time<method>.txt)``; raises
    ValueError for a method, split, resolution or scene name the benchmark rejects."""
    if not _METHOD_RE.match(method):
        raise ValueError(f"Middlebury method name must be letters and digits only, got {method!r}")
    if split not in ("training", "test"):
        raise ValueError(f"Middlebury split must be 'training' or 'test', got {split!r}")
    if resolution not in ("F", "H", "Q"):
        raise ValueError(f"Middlebury resolution must be F, H or Q, got {resolution!r}")
    folder = Path(out_dir) / f"{split}{resolution}" / _check_name(scene, "scene")
    return folder / f"disp0{method}.pfm", folder / f"time{method}.txt"


def eth3d_paths(out_dir: str | os.PathLike, scene: str) -> tuple[Path, Path]:
    """``(low_res_two_view/<scene>.pfm, .../<scene>.txt)``; ValueError for a bad name."""
    folder = Path(out_dir) / "low_res_two_view"
    _check_name(scene, "scene")
    return folder / f"{scene}.pfm", folder / f"{scene}.txt"


def write_middlebury(
    out_dir: str | os.PathLike,
    scene: str,
    disp: np.ndarray,
    seconds: float,
    method: str = "PromptStereo",
    split: str = "training",
    resolution: str = "H",
) -> tuple[Path, Path]:
    """Write ``<split><res>/<scene>/disp0<method>.pfm`` and ``time<method>.txt``.

    The time file holds only the runtime in seconds as an ASCII float.
    ``method`` must be alphanumeric (the benchmark uses ``_s`` as a suffix).
    """
    pfm, txt = middlebury_paths(out_dir, scene, method, split, resolution)
    fileio.write_pfm(pfm, _check_disp(disp))
    fileio.write_text(txt, f"{float(seconds):.6f}\n")
    return pfm, txt


def write_eth3d(out_dir: str | os.PathLike, scene: str, disp: np.ndarray, seconds: float) -> tuple[Path, Path]:
    """Write ``low_res_two_view/<scene>.pfm`` and ``<scene>.txt`` (``runtime <s>``)."""
    pfm, txt = eth3d_paths(out_dir, scene)
    fileio.write_pfm(pfm, _check_disp(disp))
    fileio.write_text(txt, f"runtime {float(seconds):.6f}\n")
    return pfm, txt


SUBMISSION_KINDS = ("kitti", "middlebury", "eth3d")


class SubmissionWriter:
    """Dispatch ``add(name, disp, seconds)`` to one benchmark's writer.

    Parameters
    ----------
    kind : {"kitti", "middlebury", "eth3d"}
    out_dir : path-like
    **options
        Passed to the writer (``method``, ``split``, ``resolution`` for Middlebury).
    """

    def __init__(self, kind: str, out_dir: str | os.PathLike, **options):
        if kind not in SUBMISSION_KINDS:
            raise ValueError(f"unknown submission kind {kind!r}; choose from {', '.join(SUBMISSION_KINDS)}")
        self.kind = kind
        self.out_dir = Path(out_dir)
        self.options = options
        self.written: list[Path] = []

    def paths(self, name: str) -> list[Path]:
        """The files ``add(name, ...)`` would write; ValueError for a name or option the
        benchmark rejects, so a whole run can be checked before it starts."""
        if self.kind == "kitti":
            return [kitti_path(self.out_dir, name)]
        if self.kind == "middlebury":
            return list(middlebury_paths(self.out_dir, name, **self.options))
        return list(eth3d_paths(self.out_dir, name))

    def add(self, name: str, disp: np.ndarray, seconds: float) -> list[Path]:
        if self.kind == "kitti":
            paths = [write_kitti(self.out_dir, name, disp)]
        elif self.kind == "middlebury":
            paths = list(write_middlebury(self.out_dir, name, disp, seconds, **self.options))
        else:
            paths = list(write_eth3d(self.out_dir, name, disp, seconds))
        self.written.extend(paths)
        return paths
