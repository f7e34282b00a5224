"""Metric depth and point clouds from disparity, and the calibration files that give them.

A rectified pair with focal length ``fx`` (px) and baseline ``B`` has
``depth = fx * B / (disparity + doffs)``; ``doffs`` is the principal-point
offset between the two cameras (Middlebury's ``doffs``, 0 elsewhere). Depth is
in the unit of ``B`` (metres here: Middlebury's millimetres are converted).
Pixels whose ``disparity + doffs <= 0`` or that are not finite have no depth
(NaN).
"""

from __future__ import annotations

import os
import re
import struct
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from . import fileio

__all__ = [
    "Calibration",
    "CalibrationError",
    "parse_intrinsics",
    "read_calibration",
    "parse_middlebury_calib",
    "parse_kitti_calib",
    "find_calibration",
    "check_size",
    "depth_from_disparity",
    "point_cloud",
    "write_ply",
    "read_ply",
    "write_depth",
    "DEPTH_FORMATS",
]

DEPTH_FORMATS = ("npy", "pfm", "png16")
#: The 16-bit depth PNG stores millimetres; 0 means "no depth".
DEPTH_PNG_SCALE = 1000.0


class CalibrationError(ValueError):
    """A calibration that cannot be read or makes no sense; ``problem`` and ``path`` as fileio.ImageReadError."""

    def __init__(self, problem: str, path: str | os.PathLike | None = None):
        self.problem = problem
        self.path = "" if path is None else str(path)
        super().__init__(f"{problem} ({self.path})" if path is not None else problem)


@dataclass(frozen=True)
class Calibration:
    """Pinhole intrinsics of the left camera and the stereo baseline.

    ``baseline`` is None when only intrinsics are known (no depth without it).
    ``source`` names where the values came from, for messages.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    baseline: float | None = None
    doffs: float = 0.0
    source: str = ""
    width: int | None = None  # image width the file is for (Middlebury's width=), None: unknown

    def with_baseline(self, baseline: float | None) -> "Calibration":
        return self if baseline is None else replace(self, baseline=float(baseline))

    def scaled(self, sx: float, sy: float) -> "Calibration":
        """The calibration of the same camera resized by ``sx`` (width) and ``sy`` (height)."""
        return replace(self, fx=self.fx * sx, fy=self.fy * sy, cx=self.cx * sx, cy=self.cy * sy,
                       doffs=self.doffs * sx)


def _floats(text: str, what: str, path) -> list[float]:
    try:
        return [float(x) for x in re.split(r"[\s,;\[\]]+", text.strip()) if x]
    except ValueError:
        raise CalibrationError(f"{what}: not a list of numbers: {text.strip()[:80]!r}", path) from None


def _check(c: Calibration, where) -> Calibration:
    vals = (c.fx, c.fy, c.cx, c.cy, c.doffs) + (() if c.baseline is None else (c.baseline,))
    if not all(np.isfinite(vals)):
        raise CalibrationError("calibration values must be finite", where)
    if c.fx <= 0 or c.fy <= 0:
        raise CalibrationError(f"focal lengths must be positive, got fx={c.fx:g}, fy={c.fy:g}", where)
    if c.baseline is not None and c.baseline <= 0:
        raise CalibrationError(f"baseline must be positive, got {c.baseline:g}", where)
    return c


def _from_k(k: np.ndarray, where, **kw) -> Calibration:
    return _check(Calibration(float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2]),
                              source=str(where), **kw), where)


def parse_middlebury_calib(text: str, path=None) -> Calibration:
    """Middlebury ``calib.txt``: ``cam0=[f 0 cx; 0 f cy; 0 0 1]``, ``doffs``, ``baseline`` (mm).

    The baseline is returned in metres.
    """
    fields = {}
    for line in text.splitlines():
        key, sep, value = line.partition("=")
        if sep:
            fields[key.strip()] = value.strip()
    for key in ("cam0", "baseline"):
        if key not in fields:
            raise CalibrationError(f"Middlebury calib.txt without {key}=", path)
    k = _floats(fields["cam0"], "cam0", path)
    if len(k) != 9:
        raise CalibrationError(f"cam0 must be a 3x3 matrix, got {len(k)} numbers", path)
    b = _floats(fields["baseline"], "baseline", path)
    doffs = _floats(fields.get("doffs", "0"), "doffs", path)
    if len(b) != 1 or len(doffs) != 1:
        raise CalibrationError("baseline and doffs must be single numbers", path)
    width = _floats(fields["width"], "width", path) if "width" in fields else []
    return _from_k(np.array(k).reshape(3, 3), path, baseline=b[0] / 1000.0, doffs=doffs[0],
                   width=int(width[0]) if len(width) == 1 else None)


def parse_kitti_calib(text: str, path=None) -> Calibration:
    """KITTI calibration: ``calib_cam_to_cam.txt`` (``P_rect_02``/``P_rect_03``) or the per-frame
    ``calib/*.txt`` of the object/stereo benchmarks (``P2``/``P3``).

    The left camera is camera 2; the baseline (m) is ``(P2[0,3] - P3[0,3]) / P2[0,0]``
    (each ``P[0,3] = -fx * t_x`` of its camera).
    """
    rows = {}
    for line in text.splitlines():
        key, sep, value = line.partition(":")
        if sep:
            rows[key.strip()] = value
    for lk, rk in (("P_rect_02", "P_rect_03"), ("P2", "P3")):
        if lk in rows and rk in rows:
            p2 = np.array(_floats(rows[lk], lk, path))
            p3 = np.array(_floats(rows[rk], rk, path))
            if p2.size != 12 or p3.size != 12:
                raise CalibrationError(f"{lk}/{rk} must be 3x4 matrices (12 numbers)", path)
            p2, p3 = p2.reshape(3, 4), p3.reshape(3, 4)
            if p2[0, 0] <= 0:
                raise CalibrationError(f"{lk} has a non-positive focal length", path)
            baseline = (p2[0, 3] - p3[0, 3]) / p2[0, 0]
            return _from_k(p2[:, :3], path, baseline=float(baseline))
    raise CalibrationError("KITTI calibration without P_rect_02/P_rect_03 or P2/P3", path)


def parse_intrinsics(spec: str) -> Calibration:
    """``fx,fy,cx,cy``, or a file: a 3x3 K matrix (9 numbers, any layout), a Middlebury
    ``calib.txt`` or a KITTI calibration file (these also give the baseline)."""
    p = Path(spec)
    if p.is_file():
        return read_calibration(p)
    nums = _floats(spec, "--intrinsics", None) if re.fullmatch(r"[\s\d.,eE+-]+", spec) else None
    if nums is None:
        raise CalibrationError("intrinsics file not found (or give fx,fy,cx,cy)", spec)
    if len(nums) != 4:
        raise CalibrationError(f"--intrinsics needs fx,fy,cx,cy (4 numbers), got {len(nums)}", spec)
    return _check(Calibration(*nums, source="--intrinsics"), spec)


def read_calibration(path: str | os.PathLike) -> Calibration:
    """Read a calibration file, telling the format from its content (see :func:`parse_intrinsics`)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8", errors="replace")
    except OSError as e:
        raise CalibrationError(f"cannot read calibration: {e.strerror or e}", p) from None
    if re.search(r"^\s*cam0\s*=", text, re.M):
        return parse_middlebury_calib(text, p)
    if re.search(r"^\s*(P_rect_02|P2)\s*:", text, re.M):
        return parse_kitti_calib(text, p)
    k = _floats(text, "K matrix", p)
    if len(k) != 9:
        raise CalibrationError(f"a K-matrix file must hold 9 numbers (3x3), got {len(k)}", p)
    k = np.array(k).reshape(3, 3)
    if abs(k[2, 2] - 1) > 1e-6 or abs(k[2, 0]) + abs(k[2, 1]) > 1e-9:
        raise CalibrationError("not a camera matrix: the last row must be 0 0 1", p)
    return _from_k(k, p)


def find_calibration(left: Path) -> Path | None:
    """The calibration file beside a left image, if any.

    Middlebury scene: ``<scene>/calib.txt``. KITTI tree ``<root>/image_2/<id>_10.png``:
    ``<root>/calib_cam_to_cam/<id>.txt`` (stereo 2015), ``<root>/calib/<id>.txt``
    (stereo 2012 / object), or a ``calib_cam_to_cam.txt`` in ``<root>`` or above (raw data).
    """
    left = Path(left)
    scene = left.parent / "calib.txt"
    if left.stem == "im0" and scene.is_file():
        return scene
    if left.parent.name in ("image_2", "colored_0"):
        root = left.parent.parent
        frame = left.stem.split("_")[0]
        for sub in ("calib_cam_to_cam", "calib"):
            f = root / sub / f"{frame}.txt"
            if f.is_file():
                return f
        for d in (root, root.parent, root.parent.parent):
            f = d / "calib_cam_to_cam.txt"
            if f.is_file():
                return f
    return scene if scene.is_file() else None


def check_size(calib: Calibration, width: int) -> None:
    """Refuse a calibration made for another image width (the focal length would be wrong)."""
    if calib.width is not None and calib.width != width:
        raise CalibrationError(f"the calibration is for images {calib.width} px wide but the image is {width} px "
                               "wide (resized images need a scaled calibration)", calib.source)


def depth_from_disparity(disp: np.ndarray, calib: Calibration) -> np.ndarray:
    """``float32 [H, W]`` depth ``fx * B / (disp + doffs)``; NaN where ``disp + doffs <= 0`` or not finite."""
    if calib.baseline is None:
        raise CalibrationError("no baseline: give --baseline or a calibration file that has one", calib.source)
    d = np.asarray(disp, dtype=np.float64) + calib.doffs
    ok = np.isfinite(d) & (d > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.where(ok, calib.fx * calib.baseline / np.where(ok, d, 1.0), np.nan)
    return z.astype(np.float32)


def point_cloud(depth: np.ndarray, image: np.ndarray, calib: Calibration, max_depth: float | None = None,
                stride: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Back-project ``depth [H, W]`` with the left ``image uint8 [H, W, 3]``.

    Every ``stride``-th pixel in each direction with a finite depth (and, with
    ``max_depth``, depth <= max_depth) becomes a point
    ``((u - cx) z / fx, (v - cy) z / fy, z)`` in the left camera frame (x right, y down).

    Returns
    -------
    xyz : ``float32 [N, 3]``; rgb : ``uint8 [N, 3]``.
    """
    if stride < 1:
        raise ValueError(f"stride must be at least 1, got {stride}")
    z = np.asarray(depth, dtype=np.float64)[::stride, ::stride]
    h, w = np.asarray(depth).shape
    v, u = np.mgrid[0:h:stride, 0:w:stride].astype(np.float64)
    keep = np.isfinite(z) & (z > 0)
    if max_depth is not None:
        keep &= z <= max_depth
    z = z[keep]
    x = (u[keep] - calib.cx) * z / calib.fx
    y = (v[keep] - calib.cy) * z / calib.fy
    rgb = np.asarray(image)[::stride, ::stride][keep]
    return np.stack([x, y, z], axis=1).astype(np.float32), np.ascontiguousarray(rgb, dtype=np.uint8)


_PLY_DTYPE = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1")])


def write_ply(path: str | os.PathLike, xyz: np.ndarray, rgb: np.ndarray) -> None:
    """Write a coloured binary little-endian PLY atomically (``xyz float [N,3]``, ``rgb uint8 [N,3]``)."""
    xyz, rgb = np.asarray(xyz), np.asarray(rgb)
    if xyz.ndim != 2 or xyz.shape[1] != 3 or rgb.shape != xyz.shape:
        raise ValueError(f"write_ply needs xyz [N,3] and rgb [N,3], got {xyz.shape} and {rgb.shape}")
    rec = np.empty(len(xyz), _PLY_DTYPE)
    for i, k in enumerate("xyz"):
        rec[k] = xyz[:, i]
    for i, k in enumerate(("red", "green", "blue")):
        rec[k] = rgb[:, i]
    header = ("ply\nformat binary_little_endian 1.0\ncomment made by ps-jax\n"
              f"element vertex {len(rec)}\n"
              "property float x\nproperty float y\nproperty float z\n"
              "property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n")
    with fileio.atomic_write(path, "wb") as f:
        f.write(header.encode("ascii"))
        f.write(rec.tobytes())


def read_ply(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Read a PLY written by :func:`write_ply`; returns ``(xyz [N,3], rgb [N,3])``."""
    data = Path(path).read_bytes()
    end = data.find(b"end_header\n")
    if not data.startswith(b"ply\n") or end < 0:
        raise ValueError(f"not a PLY file ({path})")
    header = data[:end].decode("ascii").splitlines()
    if "format binary_little_endian 1.0" not in header:
        raise ValueError(f"only binary little-endian PLY is read ({path})")
    n = int(next(x for x in header if x.startswith("element vertex")).split()[-1])
    rec = np.frombuffer(data, _PLY_DTYPE, count=n, offset=end + len(b"end_header\n"))
    if len(data) - end - len(b"end_header\n") != n * _PLY_DTYPE.itemsize:
        raise ValueError(f"PLY body does not hold {n} vertices ({path})")
    xyz = np.stack([rec["x"], rec["y"], rec["z"]], axis=1)
    rgb = np.stack([rec["red"], rec["green"], rec["blue"]], axis=1)
    return xyz, rgb


def write_depth(path: str | os.PathLike, depth: np.ndarray, fmt: str) -> int:
    """Write ``depth [H, W]`` (metres, NaN = none) as ``npy``/``pfm`` (float32 metres, NaN kept as inf)
    or ``png16`` (uint16 millimetres, 0 = none). Returns the number of valid pixels that
    did not fit (png16 beyond 65.535 m, written as 0)."""
    z = np.asarray(depth, dtype=np.float32)
    if fmt == "npy":
        fileio.write_npy(path, z)
        return 0
    if fmt == "pfm":
        fileio.write_pfm(path, np.where(np.isfinite(z), z, np.inf).astype(np.float32))
        return 0
    if fmt == "png16":
        mm = np.round(np.where(np.isfinite(z), z, 0.0).astype(np.float64) * DEPTH_PNG_SCALE)
        over = mm > 65535
        fileio.write_png(path, np.where(over | (mm < 1), 0, mm).astype(np.uint16))
        return int(over.sum())
    raise ValueError(f"unknown depth format {fmt!r}; use {', '.join(DEPTH_FORMATS)}")
