"""Progress display: one bar text and a single-line progress bar on stderr.

``bar_text`` draws ``[####....]`` for a fraction; :class:`Progress` redraws it
on a terminal (the CLI commands), and the training log prints it on each step
line. Our own rather than tqdm: the CLI prints one plain line per step when its
output is a log file, leaves compile time out of the ETA, and lets result lines
print between redraws; that is the short class below, without a dependency.
"""

from __future__ import annotations

import math
import sys
import time

__all__ = ["bar_text", "Progress"]


def bar_text(fraction: float, width: int, empty: str = ".") -> str:
    """``[###...]``: ``round(fraction * width)`` filled cells of ``width``."""
    fill = int(round(min(max(fraction, 0.0), 1.0) * width))
    return "[" + "#" * fill + empty * (width - fill) + "]"


class Progress:
    """Single-line progress bar on stderr, drawn only on a terminal.

    Parameters
    ----------
    total : int
        Number of steps; no bar for a single step.
    lines : bool, optional
        Print one line per step on stdout (default: when stdout is not a terminal,
        e.g. a log file).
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
        # compile time is a one-off: the remaining steps will not pay it again
        elapsed = time.perf_counter() - self.start - self.excluded
        eta = max(elapsed, 0.0) / self.done * (self.total - self.done) if self.done else float("nan")
        eta_s = f"eta {eta:5.0f}s" if math.isfinite(eta) else "eta    ?"
        bar = bar_text(self.done / max(self.total, 1), self.width)
        line = f"{self.label} {bar} {self.done}/{self.total} {eta_s} {note}"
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
