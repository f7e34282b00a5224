"""Command line: ``ps-jax infer``, ``ps-jax demo``, ``ps-jax eval``, ``ps-jax export``.

Bad input (missing or unreadable files, pairs of different sizes, empty
folders, checkpoints that do not fit, an output that would replace an input,
a size over the memory estimate) ends with exit code 2 and one line
``ps-jax: error: <problem> (<file>)`` on stderr. ``infer`` and ``eval`` check
every input before the model loads. With ``--skip-bad`` bad inputs are
reported and skipped; a run that skipped any input, or whose prediction for
some pair was not finite (nothing is written for that pair), finishes its
other pairs and exits with code 3. Every output file is written atomically,
and output folders are only created when the first file is written, so a run
that fails on its first input leaves nothing behind.
"""

from __future__ import annotations

import argparse
import csv
import glob
import io as _stdio
import json
import math
import os
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path, PurePath
from typing import Sequence

import numpy as np

from . import colormap
from . import datasets as ds_mod
from . import geometry
from . import fileio
from . import metrics as metrics_mod
from . import protocol, provenance
from . import submission as sub_mod

PROG = "ps-jax"
IMAGE_EXTS = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".ppm", ".pgm", ".webp"}
FORMATS = ("pfm", "png16", "npy")
MOTORCYCLE = ("motorcycle_left.png", "motorcycle_right.png", "motorcycle_disp.npz")
EXIT_BAD_INPUT = 2
EXIT_INCOMPLETE = 3  # finished, but some pairs were skipped or gave a non-finite prediction


class CLIError(Exception):
    """A user-facing failure: printed as one line, exit code 2."""

    def __init__(self, problem: str, path: str | os.PathLike | None = None):
        self.problem = _one_line(problem)
        if len(self.problem) > 600:
            # loaders may list hundreds of keys; keep the line readable
            self.problem = self.problem[:600] + " ..."
        self.path = None if path is None else str(path)
        super().__init__(self.line())

    def line(self) -> str:
        if self.path and self.path not in self.problem:
            return f"{self.problem} ({self.path})"
        return self.problem


def _one_line(text: object) -> str:
    return " ".join(str(text).split())


class _Parser(argparse.ArgumentParser):
    # one error line instead of argparse's usage dump
    def error(self, message: str):
        raise CLIError(f"{message} (see '{self.prog} --help')")


# ---------------------------------------------------------------------------
# progress and timing


class Progress:
    """Single-line progress bar on stderr, drawn only on a terminal.

    Parameters
    ----------
    total : int
        Number of steps; no bar for a single step.
    """

    def __init__(self, total: int, label: str = "", stream=None, enabled: bool | None = None, width: int = 28,
                 lines: bool | None = None):
        self.total = total
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        if enabled is None:
            enabled = total > 1 and hasattr(self.stream, "isatty") and self.stream.isatty()
        self.enabled = enabled
        if lines is None:
            # a log file gets one line per step instead of a bar it cannot show
            lines = total > 1 and not (hasattr(sys.stdout, "isatty") and sys.stdout.isatty())
        self.lines = lines
        self.width = width
        self.done = 0
        self.start = time.perf_counter()
        self.excluded = 0.0
        self._drawn = False

    def _draw(self, note: str = "") -> None:
        if not self.enabled:
            return
        frac = self.done / max(self.total, 1)
        fill = int(round(frac * self.width))
        # compile time is a one-off: the remaining steps will not pay it again
        elapsed = time.perf_counter() - self.start - self.excluded
        eta = max(elapsed, 0.0) / self.done * (self.total - self.done) if self.done else float("nan")
        eta_s = f"eta {eta:5.0f}s" if math.isfinite(eta) else "eta    ?"
        line = f"{self.label} [{'#' * fill}{'.' * (self.width - fill)}] {self.done}/{self.total} {eta_s} {note}"
        self.stream.write("\r" + line[:150] + "\033[K")
        self.stream.flush()
        self._drawn = True

    def update(self, note: str = "", exclude_s: float = 0.0) -> None:
        """One step done; ``exclude_s`` seconds of it (compiling) are left out of the ETA."""
        self.done += 1
        self.excluded += exclude_s
        if self.lines:
            self.print(f"{self.label} {self.done}/{self.total} {note} "
                       f"({time.perf_counter() - self.start:.1f} s elapsed)".replace("  ", " "))
        self._draw(note)

    def clear(self) -> None:
        if self._drawn:
            self.stream.write("\r\033[K")
            self.stream.flush()
            self._drawn = False

    def print(self, *args) -> None:
        """Print a line to stdout without breaking the bar."""
        drawn = self._drawn
        self.clear()
        print(*args, flush=True)
        if drawn:
            self._draw()


class Runner:
    """Call ``model.predict`` and time it, keeping compilation apart.

    JAX compiles once per padded input shape, so the first call of each
    padded shape is recorded as compile time. With ``retime`` that first pair
    is run once more so that every pair also gets a steady-state time.
    """

    def __init__(self, model, iters: int, retime: bool = True, log=None, **predict_options):
        self.model = model
        self.iters = iters
        self.retime = retime
        self.log = log  # called with a line when a new shape compiles (None: quiet)
        # only options that were set are passed, so any object with predict(l, r, iters) works
        self.options = {k: v for k, v in predict_options.items() if v is not None}
        self.compile_s: dict[tuple[int, int], float] = {}
        self.times: list[float] = []

    def padded_shape(self, h: int, w: int) -> tuple[int, int]:
        f = getattr(self.model, "padded_shape", None)
        if callable(f):
            ph, pw = f(h, w)
            return int(ph), int(pw)
        return -(-h // 32) * 32, -(-w // 32) * 32

    def _predict(self, left: np.ndarray, right: np.ndarray, path) -> tuple[np.ndarray, float]:
        t0 = time.perf_counter()
        try:
            disp = self.model.predict(left, right, iters=self.iters, **self.options)
        except ValueError as e:
            raise CLIError(str(e), path) from None
        disp = np.asarray(disp, dtype=np.float32)
        if disp.ndim == 3 and disp.shape[0] == 1:
            disp = disp[0]
        return disp, time.perf_counter() - t0

    def __call__(self, left: np.ndarray, right: np.ndarray, path=None) -> tuple[np.ndarray, float]:
        """Return ``(disp [H, W], seconds)``; without ``retime`` a first call's seconds include compiling."""
        key = self.padded_shape(*left.shape[:2])
        first = key not in self.compile_s
        if first and self.log is not None:
            self.log(f"compiling for {key[0]} x {key[1]} (padded) ...")
        disp, dt = self._predict(left, right, path)
        if not first:
            self.times.append(dt)
            return disp, dt
        self.compile_s[key] = dt
        if self.log is not None:
            self.log(f"compiled and ran the first pair at {key[0]} x {key[1]} in {dt:.1f} s")
        if not self.retime:
            return disp, dt
        disp, dt = self._predict(left, right, path)
        self.times.append(dt)
        return disp, dt

    def report(self) -> list[str]:
        lines = [
            f"compile (first call, {h}x{w} padded): {s:.2f} s" for (h, w), s in self.compile_s.items()
        ]
        if self.times:
            lines.append(
                f"time per pair, excluding compile: {np.mean(self.times):.3f} s "
                f"(mean of {len(self.times)}, iters {self.iters})"
            )
        else:
            lines.append("time per pair, excluding compile: n/a (only first calls were run)")
        return lines


# ---------------------------------------------------------------------------
# model


def _load_model(args) -> object:
    ckpt = getattr(args, "checkpoint", None)
    if ckpt is not None:
        p = Path(ckpt)
        if not p.exists():
            raise CLIError("checkpoint not found", p)
        if p.is_dir() and not any(p.iterdir()):
            raise CLIError("checkpoint folder is empty", p)
    try:
        import ps_jax
    except ImportError as e:  # pragma: no cover - packaging problem
        raise CLIError(f"cannot import the model package: {e}") from None
    load = getattr(ps_jax, "load_model", None)
    if not callable(load):
        raise CLIError("the installed ps_jax has no load_model()")
    where = ckpt if ckpt is not None else "package default weights"
    # load_model turns jax's persistent compilation cache on unless told not to
    extra = {"compilation_cache": False} if getattr(args, "no_compilation_cache", False) else {}
    print(f"loading {where} ...", flush=True)
    t0 = time.perf_counter()
    try:
        model = load(
            path=ckpt,
            preset=getattr(args, "preset", None),
            max_disp=getattr(args, "max_disp", None),
            dtype=getattr(args, "dtype", "float32"),
            **extra,
        )
    except FileNotFoundError as e:
        raise CLIError(e.strerror or str(e) or "file not found", e.filename or where) from None
    except (KeyboardInterrupt, MemoryError):
        raise
    except Exception as e:
        # any loader failure (bad format, missing or mis-shaped keys) is a bad-input error
        raise CLIError(f"cannot load checkpoint: {e}", where) from None
    print(f"loaded in {time.perf_counter() - t0:.1f} s", flush=True)
    return model


def _model_banner(model, dtype: str, iters: int) -> list[str]:
    name = getattr(model, "name", "model")
    trained = getattr(model, "trained", True)
    max_disp = getattr(getattr(model, "config", None), "max_disp", None)
    lines = [f"model: {name} (max_disp {max_disp}, dtype {dtype}, iters {iters})"]
    if trained is False:
        lines.append("note: running with UNTRAINED weights: the disparities and scores are meaningless")
    return lines


def _max_disp(model) -> float | None:
    return getattr(getattr(model, "config", None), "max_disp", None)


# ---------------------------------------------------------------------------
# input resolution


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


def _attach_gt(pairs: list[Pair], spec: str) -> None:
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


def _read_pair(pair: Pair, max_pixels: int | None = fileio.MAX_PIXELS) -> tuple[np.ndarray, np.ndarray]:
    left = fileio.read_image(pair.left, max_pixels=max_pixels)
    right = fileio.read_image(pair.right, max_pixels=max_pixels)
    if left.shape != right.shape:
        raise CLIError(
            f"left image is {left.shape[1]}x{left.shape[0]} but right image is {right.shape[1]}x{right.shape[0]}",
            pair.right,
        )
    return left, right


def _read_inputs(pair: Pair, max_pixels: int | None = fileio.MAX_PIXELS
                 ) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray] | None]:
    left, right = _read_pair(pair, max_pixels)
    if pair.gt is None:
        return left, right, None
    gt = fileio.read_disparity(pair.gt, max_pixels=max_pixels)
    if gt[0].shape != left.shape[:2]:
        raise CLIError(
            f"ground truth is {gt[0].shape[1]}x{gt[0].shape[0]} but the images are "
            f"{left.shape[1]}x{left.shape[0]}", pair.gt,
        )
    return left, right, gt


def _problem(e: Exception) -> str:
    """One line for a bad-input exception (CLIError, ImageReadError, DatasetError)."""
    if isinstance(e, CLIError):
        return e.line()
    return f"{_one_line(e.problem)} ({e.path})"


BAD_INPUT = (CLIError, fileio.ImageReadError, ds_mod.DatasetError)


def _check_range(left: np.ndarray, where, strict: bool) -> None:
    # images are 8-bit here; values all <= 1 mean 0..1 data stored as bytes (a black picture)
    if left.size and int(left.max()) <= 1:
        msg = f"image values are all 0 or 1: expected RGB 0..255 (0..1 data saved as 8-bit?) ({where})"
        if strict:
            raise CLIError(msg)
        print(f"{PROG}: warning: {msg}", file=sys.stderr)


class Skips:
    """Bad inputs met under ``--skip-bad`` and pairs whose prediction was not finite."""

    def __init__(self, skip_bad: bool):
        self.skip_bad = skip_bad
        self.skipped: list[dict] = []
        self.nonfinite: list[dict] = []

    def bad(self, name: str, e: Exception, total: int) -> None:
        """Record a bad input; without ``--skip-bad`` it stops the run (exit 2)."""
        line = _problem(e)
        if not self.skip_bad:
            hint = "" if total == 1 else " (--skip-bad skips bad pairs and runs the rest)"
            raise CLIError(line + hint) from None
        self.skipped.append({"name": name, "problem": line})
        print(f"{PROG}: skipped {name}: {line}", file=sys.stderr)

    def check_finite(self, name: str, disp: np.ndarray, where) -> bool:
        """True if ``disp`` is finite; otherwise report it (nothing is written for it)."""
        n = int((~np.isfinite(disp)).sum())
        if n == 0:
            return True
        self.nonfinite.append({"name": name, "nonfinite_pixels": n})
        print(f"{PROG}: error: prediction for {name} has {n} non-finite pixels (NaN/inf) of {disp.size}; "
              f"no picture written for it ({where})", file=sys.stderr)
        return False

    def exit_code(self) -> int:
        if not (self.skipped or self.nonfinite):
            return 0
        print(f"{PROG}: incomplete: {len(self.skipped)} skipped, {len(self.nonfinite)} with a non-finite "
              f"prediction (exit code {EXIT_INCOMPLETE})", file=sys.stderr)
        return EXIT_INCOMPLETE


def _warn_saturated(name: str, disp: np.ndarray, model_max: float | None, bar: "Progress") -> None:
    if model_max is None:
        return
    frac = metrics_mod.saturated_fraction(disp, model_max)
    if frac > metrics_mod.SATURATION_WARN:
        bar.clear()
        print(f"{PROG}: warning: {name}: {100 * frac:.1f} % of the pixels are within 1 px of the model's "
              f"max_disp {model_max:g}; the scene likely has larger disparities than the model can "
              f"represent (raise --max-disp)", file=sys.stderr)


# ---------------------------------------------------------------------------
# outputs: never over an input, writable before the work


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


def _check_out_dir(out: Path) -> None:
    check_writable(out)


def _parse_formats(text: str) -> list[str]:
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


def _max_pixels(args) -> int | None:
    mp = getattr(args, "max_megapixels", None)
    if mp is None:
        return fileio.MAX_PIXELS
    if mp <= 0:
        raise CLIError("--max-megapixels must be positive")
    return int(mp * 1e6)


def _check_memory(model, sizes: dict, max_memory: int | None, skip_bad: bool) -> dict:
    """Check the memory estimate of every distinct image size before running.

    ``sizes`` maps ``(h, w)`` to the ``(name, file)`` of its first pair. Without
    ``--skip-bad`` the first refused size stops the run; with it, return
    ``{(h, w): message}`` of the refused sizes (every pair of such a size is skipped)."""
    check = getattr(model, "check_memory", None)
    refused = {}
    if not callable(check):
        return refused
    for (h, w), (name, where) in sorted(sizes.items()):
        try:
            check(h, w, 1, max_memory)
        except ValueError as e:
            if not skip_bad:
                raise CLIError(str(e), where) from None
            refused[(h, w)] = str(e)
    return refused


# ---------------------------------------------------------------------------
# subcommands


def _depth_formats(args) -> list[str]:
    text = args.depth_format
    if text is None:
        return ["npy"] if (args.depth or args.intrinsics) else []
    fmts = [f.strip().lower() for f in text.split(",") if f.strip()]
    for f in fmts:
        if f not in geometry.DEPTH_FORMATS:
            raise CLIError(f"unknown depth format {f!r}; use any of {', '.join(geometry.DEPTH_FORMATS)}")
    return list(dict.fromkeys(fmts))


def _calibrations(args, pairs: list[Pair], wanted: bool) -> dict[str, geometry.Calibration]:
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


def _extra_outputs(out: Path, name: str, args, depth_formats: Sequence[str], geo: bool, with_gt: bool) -> dict:
    """Depth, point-cloud and picture files of one pair beyond :func:`planned_outputs`."""
    names = {"npy": f"{name}_depth.npy", "pfm": f"{name}_depth.pfm", "png16": f"{name}_depth16.png"}
    extra = {}
    if geo:
        extra.update({f"depth_{f}": out / names[f] for f in depth_formats})
        if args.ply:
            extra["ply"] = out / f"{name}.ply"
    if with_gt and args.log_error:
        extra["log_error"] = out / f"{name}_error_log.png"
    if args.side_by_side:
        extra["side"] = out / f"{name}_side.png"
    return extra


def _write_extras(extra: dict, disp, left, gt, calib, args, color: str, bar) -> int:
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


def _check_scale(scale: float | None) -> float | None:
    if scale is None or scale == 1:
        return None
    if not (math.isfinite(scale) and 0 < scale <= 1):
        raise CLIError(f"--scale must be in (0, 1], got {scale:g}")
    return scale


def cmd_infer(args) -> int:
    formats = _parse_formats(args.format)
    depth_formats = _depth_formats(args)
    scale = _check_scale(args.scale)
    if args.ply_stride < 1:
        raise CLIError("--ply-stride must be at least 1")
    if args.max_depth is not None and not args.max_depth > 0:
        raise CLIError("--max-depth must be positive")
    out = Path(args.out)
    max_pixels = _max_pixels(args)
    max_memory = parse_bytes(args.max_memory) if args.max_memory else None
    if out.exists() and not out.is_dir():
        raise CLIError("output path exists and is not a folder", out)
    pairs = resolve_pairs(args.inputs)
    if args.gt:
        _attach_gt(pairs, args.gt)
    elif args.no_gt:
        for pair in pairs:
            pair.gt = None
    geo = bool(depth_formats or args.ply)
    calibs = _calibrations(args, pairs, geo)
    inputs = [p for pair in pairs for p in (pair.left, pair.right, pair.gt) if p is not None]
    patterns = [x for x in list(args.inputs) + ([args.gt] if args.gt else []) if glob.has_magic(x)]
    planned, extras = [], {}
    for pair in pairs:
        planned += planned_outputs(out, pair.name, formats, args.color, pair.gt is not None)
        extras[pair.name] = _extra_outputs(out, pair.name, args, depth_formats, geo, pair.gt is not None)
        planned += list(extras[pair.name].values())
    check_outputs(planned, inputs, patterns)
    check_writable(out)
    for pair in pairs:
        if pair.auto_gt:
            print(f"{pair.name}: ground truth {pair.gt}", flush=True)
    # every input is read once before the (slow) model load so bad input fails fast
    skips = Skips(args.skip_bad)
    good, sizes = [], {}
    for pair in pairs:
        try:
            left, _, _ = _read_inputs(pair, max_pixels)
            _check_range(left, pair.left, args.strict_range)
            if pair.name in calibs:
                try:
                    geometry.check_size(calibs[pair.name], left.shape[1])
                except geometry.CalibrationError as e:
                    raise CLIError(e.problem, e.path or pair.left) from None
        except BAD_INPUT as e:
            skips.bad(pair.name, e, len(pairs))
            continue
        good.append(pair)
        run_shape = colormap.scaled_shape(*left.shape[:2], scale) if scale else left.shape[:2]
        sizes.setdefault(run_shape, (pair.name, pair.left))
    if not good:
        raise CLIError(f"none of the {len(pairs)} pairs can be read")
    model = _load_model(args)
    for line in _model_banner(model, args.dtype, args.iters):
        print(line, flush=True)
    model_max = _max_disp(model)
    eval_max = args.eval_max_disp or metrics_mod.protocol_max_disp(model_max)
    refused = _check_memory(model, sizes, max_memory, args.skip_bad)
    if scale:
        for line in _memory_lines(model, sizes, scale):
            print(line, flush=True)
    bar = Progress(len(good), "infer")
    runner = Runner(model, args.iters, retime=not args.no_retime, log=bar.print, max_memory=max_memory)
    acc = metrics_mod.MetricAccumulator(args.threshold, eval_max)
    n_files = n_pairs = 0
    try:
        for pair in good:
            try:
                left, right, gt = _read_inputs(pair, max_pixels)
                run_l, run_r = left, right
                if scale:
                    shape = colormap.scaled_shape(*left.shape[:2], scale)
                    run_l, run_r = colormap.resize_image(left, shape), colormap.resize_image(right, shape)
                if run_l.shape[:2] in refused:
                    raise CLIError(refused[run_l.shape[:2]], pair.left)
                compiled = sum(runner.compile_s.values())
                disp, _ = runner(run_l, run_r, pair.left)
                compiled = sum(runner.compile_s.values()) - compiled
            except BAD_INPUT as e:
                skips.bad(pair.name, e, len(pairs))
                continue
            if not skips.check_finite(pair.name, disp, pair.left):
                bar.update(pair.name, compiled)
                continue
            _warn_saturated(pair.name, disp, model_max, bar)
            if scale:
                disp = colormap.upsample_disparity(disp, left.shape[:2])
            n_files += len(write_outputs(out, pair.name, disp, formats, args.color, gt, args.threshold, eval_max,
                                         vmin=args.vmin, vmax=args.vmax, colorbar=args.colorbar))
            n_files += _write_extras(extras[pair.name], disp, left, gt, calibs.get(pair.name), args, args.color, bar)
            n_pairs += 1
            if gt is not None:
                r = acc.add(pair.name, disp, gt[0], gt[1])
                if r.excluded:
                    bar.print(f"{pair.name}: no valid ground-truth pixel")
                else:
                    bar.print(f"{pair.name}: EPE {r.epe:.3f} px, Bad-{args.threshold:g} {r.bad:.2f} %")
            bar.update(pair.name, compiled)
    finally:
        bar.clear()
    print(f"wrote {n_files} files for {n_pairs} of {len(pairs)} pair(s) to {out}")
    if any(p.gt is not None for p in good) and n_pairs > 1:
        s = acc.summary()
        if s.images:
            print(f"mean over {s.images} image(s): EPE {s.epe:.3f} px, Bad-{args.threshold:g} {s.bad:.2f} %")
    for line in runner.report():
        print(line)
    return skips.exit_code()


def _memory_lines(model, sizes: dict, scale: float) -> list[str]:
    check = getattr(model, "check_memory", None)
    if not callable(check):
        return []
    from .memory import format_bytes

    lines = []
    for (h, w) in sorted(sizes):
        try:
            need = check(h, w, 1, 1 << 62)  # the estimate only; the limit was checked before
        except ValueError:
            continue
        if isinstance(need, (int, float)):
            lines.append(f"running at {h} x {w} (--scale {scale:g}): memory estimate {format_bytes(need)}")
    return lines


def load_motorcycle() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Middlebury 2014 Motorcycle (4x down) from the scikit-image package files.

    Returns
    -------
    left, right : np.ndarray
        ``uint8 [500, 741, 3]``.
    disp : np.ndarray
        ``float32 [500, 741]``, +inf where unknown.
    """
    try:
        from importlib.resources import files

        base = files("skimage") / "data"
    except ModuleNotFoundError:
        raise CLIError("the demo pair ships with scikit-image, which is not installed (pip install scikit-image)") from None
    paths = [Path(str(base / f)) for f in MOTORCYCLE]
    for p in paths:
        _need_file(p, "demo file")
    left, right = fileio.read_image(paths[0]), fileio.read_image(paths[1])
    try:
        with np.load(paths[2], allow_pickle=False) as z:
            disp = np.asarray(z[z.files[0]], dtype=np.float32)
    except (ValueError, OSError, IndexError) as e:
        raise CLIError(f"cannot read demo disparity: {e}", paths[2]) from None
    return left, right, disp


def cmd_demo(args) -> int:
    out = Path(args.out)
    _check_out_dir(out)
    left, right, gt = load_motorcycle()
    model = _load_model(args)
    for line in _model_banner(model, args.dtype, args.iters):
        print(line, flush=True)
    model_max = _max_disp(model)
    max_disp = metrics_mod.protocol_max_disp(model_max)
    # a second run only measures the steady-state time: done on request
    runner = Runner(model, args.iters, retime=args.time, log=lambda line: print(line, flush=True))
    disp, _ = runner(left, right, "motorcycle")
    skips = Skips(False)
    if not skips.check_finite("motorcycle", disp, "motorcycle"):
        return skips.exit_code()
    _warn_saturated("motorcycle", disp, model_max, Progress(1))
    valid = np.isfinite(gt).astype(np.float32)
    threshold = 2.0
    files = write_outputs(out, "motorcycle", disp, ["pfm", "png16"], args.color, (gt, valid), threshold, max_disp,
                          vmin=args.vmin, vmax=args.vmax, colorbar=args.colorbar)
    if args.side_by_side:
        lo, hi = colormap.color_range(disp, args.vmin, args.vmax, (gt, valid))
        side = out / "motorcycle_side.png"
        fileio.write_png(side, colormap.side_by_side(left, fileio.colorize(disp, cmap=args.color, vmin=lo, vmax=hi),
                                                 colormap.kitti_error_map(disp, gt, valid)))
        files.append(side)
    r = metrics_mod.image_metrics(disp, gt, valid, threshold, max_disp, name="motorcycle")
    h, w = left.shape[:2]
    print(f"Motorcycle (Middlebury 2014, {h} x {w}, from scikit-image): "
          f"{r.valid_pixels} valid GT pixels below max_disp {max_disp}")
    if r.excluded:
        print("EPE: n/a, Bad-2: n/a (no valid pixel)")
    else:
        print(f"EPE: {r.epe:.3f} px, Bad-2: {r.bad:.2f} %")
    for line in runner.report():
        print(line)
    for f in files:
        print(f"wrote {f}")
    return 0


def _parse_roots(values: Sequence[str], names: Sequence[str]) -> dict[str, Path]:
    default = None
    named = {}
    for v in values:
        key, sep, rest = v.partition("=")
        if sep and not Path(v).exists():
            try:
                named[protocol.eval_config(key).name] = Path(rest)
            except ValueError as e:
                raise CLIError(f"--root {v}: {e}") from None
        else:
            default = Path(v)
    roots = {}
    for n in names:
        r = named.get(n, default)
        if r is None:
            raise CLIError(f"no --root given for {n} (use --root PATH or --root {n}=PATH)")
        roots[n] = r
    return roots


_SUBMISSION_FOR = {"kitti": ("KITTI2012", "KITTI2015"),
                   "middlebury": ("Middlebury", "MiddleburyF", "MiddleburyH", "MiddleburyQ"), "eth3d": ("ETH3D",)}


def _finite_or_none(x):
    return x if isinstance(x, (int, float)) and math.isfinite(x) else None


def _fmt(x, nd: int) -> str:
    return "n/a" if x is None else f"{x:.{nd}f}"


def _with_resolution(name: str, resolution: str | None) -> str:
    """``Middlebury`` + ``--resolution Q`` -> ``MiddleburyQ``; other datasets have no resolution option."""
    if resolution is None:
        return name
    base = name[:-1] if name in {f"Middlebury{r}" for r in ds_mod.MIDDEVAL3_RESOLUTIONS} else name
    if base != "Middlebury":
        raise CLIError(f"--resolution applies to the Middlebury (MiddEval3) dataset, not {name}")
    return f"Middlebury{resolution}"


def _default_checkpoint(args) -> str | None:
    if args.checkpoint is not None:
        return args.checkpoint
    from . import api

    p = api._default_weights()
    return None if p is None else str(p)


def cmd_eval(args) -> int:
    try:
        names = [_with_resolution(protocol.eval_config(n.strip()).name, args.resolution)
                 for n in args.dataset.split(",") if n.strip()]
    except ValueError as e:
        raise CLIError(str(e)) from None
    if not names:
        raise CLIError("no dataset named")
    if args.submission:
        bad = [n for n in names if n not in _SUBMISSION_FOR[args.submission]]
        if bad:
            raise CLIError(f"--submission {args.submission} does not apply to {', '.join(bad)}")
    out = Path(args.out) if args.out else None
    if out is None and (args.save_pred or args.save_color or args.save_errormap or args.submission):
        raise CLIError("--save-pred, --save-color, --save-errormap and --submission need --out")
    if out is not None and out.exists() and not out.is_dir():
        raise CLIError("output path exists and is not a folder", out)
    max_pixels = _max_pixels(args)
    max_memory = parse_bytes(args.max_memory) if args.max_memory else None
    roots = _parse_roots(args.root, names)
    built = []
    for n in names:
        try:
            d = protocol.build(n, roots[n], mask=args.mask, split=args.split)
        except ds_mod.DatasetError:
            raise
        except ValueError as e:
            raise CLIError(str(e), roots[n]) from None
        d.max_pixels = max_pixels
        built.append(d)
    # plan every output and refuse names the submission writer rejects, before any work
    writers = {}
    planned, inputs = [], []
    for n, dataset in zip(names, built):
        entries = dataset.entries[: args.limit] if args.limit else dataset.entries
        cfg = protocol.eval_config(n)
        for e in entries:
            inputs.extend(p for p in (e.left, e.right, e.gt, e.mask) if p is not None)
        if out is None:
            continue
        if args.submission:
            opts = {}
            if args.submission == "middlebury":
                opts = {"method": args.method, "split": args.split or "training",
                        "resolution": cfg.kwargs.get("resolution", "H")}
            writers[n] = sub_mod.SubmissionWriter(args.submission, out / n / "submission", **opts)
        for e in entries:
            if args.save_pred:
                planned.append(out / n / "pred" / f"{e.name}.pfm")
            if args.save_color:
                planned.append(out / n / "color" / f"{e.name}.png")
            if args.save_errormap and e.gt is not None:
                planned.append(out / n / "errormap" / f"{e.name}.png")
            if n in writers:
                try:
                    planned.extend(writers[n].paths(e.name))
                except ValueError as err:
                    raise CLIError(f"--submission {args.submission}: {err}", e.left) from None
    if out is not None:
        planned += [out / "summary.json", out / "per_image.csv"]
        check_outputs(planned, inputs)
        check_writable(out)
    # read every sample (images, ground truth, masks) before the model load
    skips = Skips(args.skip_bad)
    total = sum(len(d.entries[: args.limit] if args.limit else d.entries) for d in built)
    todo, sizes = [], {}
    for n, dataset in zip(names, built):
        entries = dataset.entries[: args.limit] if args.limit else dataset.entries
        keep = []
        for i, e in enumerate(entries):
            try:
                s = dataset[i]
                _check_range(s.left, e.left, args.strict_range)
            except BAD_INPUT as err:
                skips.bad(f"{n}/{e.name}", err, total)
                continue
            keep.append(i)
            sizes.setdefault(s.left.shape[:2], (f"{n}/{e.name}", e.left))
        todo.append(keep)
    if not any(todo):
        raise CLIError(f"none of the {total} samples can be read")
    model = _load_model(args)
    for line in _model_banner(model, args.dtype, args.iters):
        print(line, flush=True)
    model_max = _max_disp(model)
    eval_max = args.eval_max_disp or metrics_mod.protocol_max_disp(model_max)
    refused = _check_memory(model, sizes, max_memory, args.skip_bad)
    runner = Runner(model, args.iters, retime=not args.no_retime, max_memory=max_memory)
    results = {}
    rows = []
    for n, dataset, keep in zip(names, built, todo):
        cfg = protocol.eval_config(n)
        thr = args.threshold if args.threshold is not None else cfg.threshold
        mask = (args.mask or cfg.mask) if cfg.mask else None
        acc = metrics_mod.MetricAccumulator(thr, eval_max)
        writer = writers.get(n)
        entries = dataset.entries[: args.limit] if args.limit else dataset.entries
        n_compile = len(runner.compile_s)
        t_start = len(runner.times)
        nonfinite = []
        bar = Progress(len(keep), n)
        runner.log = bar.print
        try:
            for i in keep:
                try:
                    s = dataset[i]
                    if s.left.shape[:2] in refused:
                        raise CLIError(refused[s.left.shape[:2]], entries[i].left)
                    compiled = sum(runner.compile_s.values())
                    disp, seconds = runner(s.left, s.right, entries[i].left)
                    compiled = sum(runner.compile_s.values()) - compiled
                except BAD_INPUT as err:
                    skips.bad(f"{n}/{entries[i].name}", err, total)
                    continue
                finite = skips.check_finite(f"{n}/{s.name}", disp, entries[i].left)
                if not finite:
                    nonfinite.append(s.name)
                else:
                    _warn_saturated(f"{n}/{s.name}", disp, model_max, bar)
                row = {"dataset": n, "name": s.name, "epe": None, "bad": None, "valid_pixels": None,
                       "excluded": None, "seconds": seconds, "status": "ok" if finite else "nonfinite", "d1": None}
                if s.disp is not None:
                    # a non-finite prediction is scored as it is: infinite error inside the mask
                    r = acc.add(s.name, disp, s.disp, s.valid)
                    row.update(epe=r.epe, bad=r.bad, valid_pixels=r.valid_pixels, excluded=r.excluded, d1=r.d1)
                    if r.excluded:
                        bar.print(f"{n}/{s.name}: no valid pixel, excluded from the mean")
                rows.append(row)
                if out is not None and finite:
                    if args.save_pred:
                        fileio.write_pfm(out / n / "pred" / f"{s.name}.pfm", disp)
                    if args.save_color:
                        lo, hi = colormap.color_range(disp, gt=None if s.disp is None else (s.disp, s.valid))
                        fileio.write_png(out / n / "color" / f"{s.name}.png",
                                     fileio.colorize(disp, cmap=args.color, vmin=lo, vmax=hi))
                    if args.save_errormap and s.disp is not None:
                        fileio.write_png(out / n / "errormap" / f"{s.name}.png",
                                     fileio.error_map(disp, s.disp, s.valid, thr, max_disp=eval_max))
                    if writer is not None:
                        writer.add(s.name, disp, seconds)
                bar.update(s.name, compiled)
        finally:
            bar.clear()
        summ = acc.summary()
        times = runner.times[t_start:]
        if summ.images:
            # the original's log line, for side-by-side comparison
            print(f"{n}/EPE: {summ.epe:.2f}, {n}/Bad {thr:g}px: {summ.bad:.2f}, {n}/D1: {summ.d1:.2f}")
        skipped_here = [x for x in skips.skipped if x["name"].startswith(n + "/")]
        results[n] = {
            "root": str(roots[n]),
            "split": args.split,
            "mask": mask,
            "threshold": thr,
            "max_disp": eval_max,
            "model_max_disp": model_max,
            "images": len(entries),
            "scored_images": summ.images,
            "excluded": summ.excluded,
            "skipped": skipped_here,
            "nonfinite": nonfinite,
            "epe": _finite_or_none(summ.epe),
            "bad": _finite_or_none(summ.bad),
            "d1": _finite_or_none(summ.d1),
            "seconds_per_image": float(np.mean(times)) if times else None,
            "compile_seconds": {f"{h}x{w}": s for (h, w), s in list(runner.compile_s.items())[n_compile:]},
        }
    # markdown table
    print()
    print("| Dataset | Mask | Images | Excluded | Skipped | EPE (px) | Bad (%) | Threshold (px) | D1 (%) | s/image |")
    print("|---|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for n, r in results.items():
        print(f"| {n} | {r['mask'] or 'n/a'} | {r['scored_images']}/{r['images']} | {len(r['excluded'])} | "
              f"{len(r['skipped'])} | {_fmt(r['epe'], 3)} | {_fmt(r['bad'], 2)} | {r['threshold']:g} | "
              f"{_fmt(r['d1'], 2)} | {_fmt(r['seconds_per_image'], 3)} |")
    print()
    for line in runner.report():
        print(line)
    if out is not None:
        summary = {
            "model": {"name": getattr(model, "name", None), "checkpoint": args.checkpoint,
                      "trained": getattr(model, "trained", None), "dtype": args.dtype, "max_disp": model_max},
            "iters": args.iters,
            "provenance": provenance.record(model, _default_checkpoint(args)),
            "complete": not (skips.skipped or skips.nonfinite),
            "datasets": results,
        }
        fileio.write_text(out / "summary.json", json.dumps(summary, indent=2, allow_nan=False) + "\n")
        buf = _stdio.StringIO()
        cols = ["dataset", "name", "epe", "bad", "valid_pixels", "excluded", "seconds", "status", "d1"]
        w = csv.DictWriter(buf, fieldnames=cols, lineterminator="\n")
        w.writeheader()
        for row in rows:
            w.writerow({k: ("" if row[k] is None else row[k]) for k in cols})
        fileio.write_text(out / "per_image.csv", buf.getvalue())
        print(f"wrote {out / 'summary.json'} and {out / 'per_image.csv'}")
    return skips.exit_code()


# ---------------------------------------------------------------------------
# parser and entry point


def _version() -> str:
    from . import __version__

    return __version__


def _preset_names() -> list[str]:
    from .config import PRESETS

    return sorted(PRESETS)


def _model_args(p: argparse.ArgumentParser, required: bool = False) -> None:
    p.add_argument("--checkpoint", required=required, default=None,
                   help="weights (.safetensors or converted folder); default: the package weights")
    p.add_argument("--preset", default=None, choices=_preset_names(), metavar="NAME",
                   help="model preset when the checkpoint does not imply one: " + ", ".join(_preset_names()))
    p.add_argument("--max-disp", type=int, default=None, help="override the cost-volume max disparity")
    p.add_argument("--dtype", choices=("float32", "bfloat16"), default="float32", help="compute dtype")
    p.add_argument("--iters", type=int, default=32, help="refinement iterations (default 32)")
    p.add_argument("--no-compilation-cache", action="store_true",
                   help="do not use the persistent compilation cache (~/.cache/ps-jax/xla; "
                        "also PS_JAX_COMPILATION_CACHE=0)")


def _safety_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--skip-bad", action="store_true",
                   help="report and skip unreadable or mismatched inputs instead of stopping; exit code 3 at the "
                        "end if anything was skipped")
    p.add_argument("--max-memory", default=None,
                   help="refuse sizes whose estimated memory exceeds this (e.g. 16G; default: available memory)")
    p.add_argument("--max-megapixels", type=float, default=None,
                   help=f"refuse images whose header declares more pixels (default {fileio.MAX_PIXELS / 1e6:g})")
    p.add_argument("--strict-range", action="store_true",
                   help="refuse (instead of warning about) images whose values are all 0 or 1")
    p.add_argument("--eval-max-disp", type=float, default=None,
                   help="ground truth at or above this is not scored (default: the protocol's "
                        f"{metrics_mod.PROTOCOL_MAX_DISP}, or the model's max_disp if larger)")


def _picture_args(p: argparse.ArgumentParser, log_error: bool = True) -> None:
    g = p.add_argument_group("pictures")
    g.add_argument("--vmin", type=float, default=None,
                   help="disparity at the bottom of the colour map (default: the ground truth's minimum, else "
                        "the prediction's 1st percentile)")
    g.add_argument("--vmax", type=float, default=None,
                   help="disparity at the top of the colour map (default: the ground truth's maximum, else the "
                        "prediction's 99th percentile)")
    g.add_argument("--colorbar", action="store_true", help="add a colour bar with its range to the colour picture")
    g.add_argument("--side-by-side", action="store_true",
                   help="also write NAME_side.png: left image | disparity | KITTI log-colour error (with ground truth)")
    if not log_error:
        return
    g.add_argument("--log-error", action="store_true",
                   help="also write NAME_error_log.png, KITTI's log-colour error map (blue small, red: error > 3 px "
                        "and > 5 %%), next to the binary NAME_error.png")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog=PROG, description="PromptStereo stereo matching in JAX.")
    parser.add_argument("--version", action="version", version=f"{PROG} {_version()}",
                        help="print the version and exit")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    p = sub.add_parser("infer", help="predict disparity for stereo pairs",
                       description="Predict disparity for LEFT RIGHT files, two folders/globs, or one folder of "
                                   "im0.png/im1.png scenes or a KITTI folder (image_2/image_3).")
    p.add_argument("inputs", nargs="+", metavar="INPUT",
                   help="LEFT RIGHT image files, two folders or globs, or one folder (scenes or KITTI)")
    _model_args(p)
    p.add_argument("--out", default="ps_jax_output", help="output folder (default ps_jax_output)")
    p.add_argument("--format", default="pfm,png16", help="comma list of pfm, png16, npy, or none (default pfm,png16)")
    p.add_argument("--color", choices=("jet", "turbo", "none"), default="jet", help="colour picture (default jet)")
    p.add_argument("--gt", default=None, help="ground truth (.pfm/.png/.npy file, folder or glob) for error maps")
    p.add_argument("--threshold", type=float, default=3.0, help="bad-pixel threshold for --gt (default 3)")
    p.add_argument("--no-retime", action="store_true",
                   help="do not rerun the first pair of each padded shape (its time then includes compilation)")
    p.add_argument("--no-gt", action="store_true",
                   help="ignore ground truth found beside the images (disp0GT.pfm, KITTI disp_occ_0/)")
    _picture_args(p)
    g = p.add_argument_group("depth and point clouds")
    g.add_argument("--intrinsics", default=None, metavar="K",
                   help="fx,fy,cx,cy, or a file with a 3x3 K matrix, a Middlebury calib.txt or a KITTI calibration "
                        "(default with --depth/--ply: calib.txt or the KITTI calibration beside the images)")
    g.add_argument("--baseline", type=float, default=None, metavar="B",
                   help="stereo baseline in metres (depth comes in its unit); overrides the calibration file's")
    g.add_argument("--depth", action="store_true",
                   help="write depth = fx * B / disparity (implied by --intrinsics or --depth-format)")
    g.add_argument("--depth-format", default=None, metavar="FMTS",
                   help="comma list of npy, pfm (float32 metres, no depth: NaN / inf), png16 (uint16 millimetres, "
                        "0 = no depth); default npy")
    g.add_argument("--ply", action="store_true", help="write a coloured binary point cloud NAME.ply")
    g.add_argument("--max-depth", type=float, default=None, metavar="M",
                   help="leave points farther than this (metres) out of the point cloud")
    g.add_argument("--ply-stride", type=int, default=1, metavar="N",
                   help="keep every N-th pixel in each direction in the point cloud (default 1)")
    p.add_argument("--scale", type=float, default=None, metavar="S",
                   help="run at S times the resolution (0 < S <= 1) and upsample the disparity back, values "
                        "times 1/S; prints the memory estimate at the scaled size")
    _safety_args(p)
    p.set_defaults(func=cmd_infer)

    p = sub.add_parser("demo", help="run on the Middlebury Motorcycle pair shipped with scikit-image")
    _model_args(p)
    p.add_argument("--out", default="ps_jax_demo", help="output folder (default ps_jax_demo)")
    p.add_argument("--color", choices=("jet", "turbo"), default="jet", help="colour map of the picture (default jet)")
    p.add_argument("--time", action="store_true",
                   help="run the pair a second time to report the steady-state time without compilation")
    _picture_args(p, log_error=False)
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("eval", help="evaluate on benchmark datasets (original protocol)",
                       description="Datasets: " + ", ".join(protocol.EVAL_CONFIGS))
    _model_args(p)
    p.add_argument("--dataset", required=True, help="comma list of " + ", ".join(protocol.EVAL_CONFIGS)
                   + " (Middlebury is MiddEval3 at H; MiddleburyF/H/Q pick the resolution)")
    p.add_argument("--resolution", choices=ds_mod.MIDDEVAL3_RESOLUTIONS, default=None,
                   help="MiddEval3 resolution for --dataset Middlebury: F (full), H (half, default) or Q (quarter)")
    p.add_argument("--root", action="append", required=True,
                   help="dataset root; repeat as NAME=PATH for different datasets")
    p.add_argument("--mask", choices=("all", "noc"), default=None, help="override the default mask")
    p.add_argument("--threshold", type=float, default=None, help="override the default bad-pixel threshold")
    p.add_argument("--split", default=None, help="override the split (e.g. testing, test: no metrics)")
    p.add_argument("--limit", type=int, default=None, help="only the first N images of each dataset")
    p.add_argument("--out", default=None, help="folder for summary.json, per_image.csv and saved pictures")
    p.add_argument("--save-pred", action="store_true", help="save predictions as PFM")
    p.add_argument("--save-color", action="store_true", help="save colour pictures")
    p.add_argument("--color", choices=("jet", "turbo"), default="jet", help="colour map of --save-color (default jet)")
    p.add_argument("--save-errormap", action="store_true", help="save bad-pixel pictures")
    p.add_argument("--submission", choices=sub_mod.SUBMISSION_KINDS, default=None,
                   help="also write benchmark submission files")
    p.add_argument("--method", default="PromptStereo", help="method name in Middlebury file names")
    p.add_argument("--no-retime", action="store_true",
                   help="do not rerun the first image of each padded shape")
    _safety_args(p)
    p.set_defaults(func=cmd_eval)

    p = sub.add_parser("export", help="write the inference at one size as a jax.export artefact",
                       description="Write OUT/ (exported.bin, weights.safetensors, meta.json): the whole "
                                   "inference, padding included, for float32 [B,H,W,3] inputs of exactly that "
                                   "size; run it with ps_jax.load_exported(OUT) or jax.export.deserialize.")
    _model_args(p)
    p.add_argument("--size", required=True, metavar="HxW", help="input height x width, e.g. 384x768")
    p.add_argument("--batch", type=int, default=1, help="batch size of the artefact (default 1)")
    p.add_argument("--platform", default=None,
                   help="comma list of platforms to lower for, e.g. cpu,cuda (default: this machine's)")
    p.add_argument("out", metavar="OUT", help="output folder (must not exist)")
    p.set_defaults(func=cmd_export)
    return parser


def cmd_export(args) -> int:
    from . import export as export_mod
    try:
        h, w = (int(v) for v in args.size.lower().split("x"))
    except ValueError:
        raise CLIError(f"--size must be HxW (e.g. 384x768), got {args.size!r}") from None
    out = Path(args.out)
    if out.exists():
        raise CLIError("output exists, not overwriting", out)
    model = _load_model(args)
    platforms = [p.strip() for p in args.platform.split(",") if p.strip()] if args.platform else None
    try:
        export_mod.save_exported(out, model, h, w, batch=args.batch, iters=args.iters, platforms=platforms)
    except ValueError as e:
        raise CLIError(str(e), out) from None
    print(f"wrote {out}: inputs float32 [{args.batch},{h},{w},3], {args.iters} iterations, "
          f"dtype {args.dtype}", flush=True)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``ps-jax``; returns the exit code."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        if getattr(args, "iters", 1) < 1:
            raise CLIError("--iters must be at least 1")
        return args.func(args) or 0
    except CLIError as e:
        print(f"{PROG}: error: {e.line()}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except (fileio.ImageReadError, ds_mod.DatasetError) as e:
        print(f"{PROG}: error: {_one_line(e.problem)} ({e.path})", file=sys.stderr)
        return EXIT_BAD_INPUT
    except OSError as e:
        # e.g. an output folder that cannot be written
        where = f" ({e.filename})" if e.filename else ""
        print(f"{PROG}: error: {_one_line(e.strerror or e)}{where}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
