"""Failures of the command line: the one-line error, skipped and non-finite pairs,
the exit codes, and the saturation warning."""

from __future__ import annotations

import os
import sys

import numpy as np

from .. import metrics
from ..datasets import DatasetError
from ..fileio import ImageReadError

PROG = "ps-jax"
EXIT_BAD_INPUT = 2
EXIT_INCOMPLETE = 3  # finished, but some pairs were skipped or gave a non-finite prediction


class CLIError(Exception):
    """A user-facing failure: printed as one line, exit code 2."""

    def __init__(self, problem: str, path: str | os.PathLike | None = None):
        self.problem = one_line(problem)
        if len(self.problem) > 600:
            # loaders may list hundreds of keys; keep the line readable
            self.problem = self.problem[:600] + " ..."
        self.path = None if path is None else str(path)
        super().__init__(self.line())

    def line(self) -> str:
        if self.path and self.path not in self.problem:
            return f"{self.problem} ({self.path})"
        return self.problem


def one_line(text: object) -> str:
    return " ".join(str(text).split())


#: Bad-input exceptions: each carries ``problem`` and ``path``.
BAD_INPUT = (CLIError, ImageReadError, DatasetError)


def as_bad_input(e: ValueError, where) -> Exception:
    """A bad-input exception for ``e``: itself when it names its file, else a CLIError at ``where``."""
    return e if isinstance(e, BAD_INPUT) else CLIError(str(e), where)


def problem(e: Exception) -> str:
    """One line for a bad-input exception (CLIError, ImageReadError, DatasetError)."""
    if isinstance(e, CLIError):
        return e.line()
    return f"{one_line(e.problem)} ({e.path})"


class Skips:
    """Bad inputs met under ``--skip-bad`` and pairs whose prediction was not finite."""

    def __init__(self, skip_bad: bool):
        self.skip_bad = skip_bad
        self.skipped: list[dict] = []
        self.nonfinite: list[dict] = []

    def bad(self, name: str, e: Exception, total: int) -> None:
        """Record a bad input; without ``--skip-bad`` it stops the run (exit 2)."""
        line = problem(e)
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


def warn_saturated(name: str, disp: np.ndarray, model_max: float | None, clear=None) -> None:
    """Warn when the prediction piles up at the model's max_disp; ``clear`` clears a progress bar first."""
    if model_max is None:
        return
    frac = metrics.saturated_fraction(disp, model_max)
    if frac > metrics.SATURATION_WARN:
        if clear is not None:
            clear()
        print(f"{PROG}: warning: {name}: {100 * frac:.1f} % of the pixels are within 1 px of the model's "
              f"max_disp {model_max:g}; the scene likely has larger disparities than the model can "
              f"represent (raise --max-disp)", file=sys.stderr)
