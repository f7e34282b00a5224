"""Evaluation: run a model over a dataset and score every image by the protocol.

:func:`evaluate` is the one evaluation loop (``ps-jax eval`` and the training
validation both use it): it reads each :class:`~ps_jax.datasets.Sample`,
predicts with a :class:`Runner` (which keeps compile time apart) and scores the
prediction with :func:`~ps_jax.metrics.image_metrics` under the protocol's
threshold and mask limit, yielding one :class:`ImageEval` per image as it goes.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Callable, Iterable, Iterator, Sequence

import numpy as np

from . import metrics

if TYPE_CHECKING:  # the dataset layer (OpenCV) loads only where data is read
    from .datasets import Sample

__all__ = ["Runner", "ImageEval", "evaluate", "protocol_threshold"]


class Runner:
    """Call ``model.predict`` and time it, keeping compilation apart.

    JAX compiles once per padded input shape, so the first call of each
    padded shape is recorded as compile time. With ``retime`` that first pair
    is run once more so that every pair also gets a steady-state time.
    ``refused`` maps ``(h, w)`` sizes to a message: a pair of such a size raises
    ``ValueError(message)`` instead of running (sizes a memory check refused).
    """

    def __init__(self, model, iters: int, retime: bool = True, log=None, refused=None, **predict_options):
        self.model = model
        # None: the model's own count (`Model.iters`; 32 for a model without one)
        self.iters = int(getattr(model, "iters", 32)) if iters is None else iters
        self.retime = retime
        self.log = log  # called with a line when a new shape compiles (None: quiet)
        self.refused = dict(refused or {})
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

    def _predict(self, left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, float]:
        t0 = time.perf_counter()
        disp = np.asarray(self.model.predict(left, right, iters=self.iters, **self.options), dtype=np.float32)
        if disp.ndim == 3 and disp.shape[0] == 1:
            disp = disp[0]
        return disp, time.perf_counter() - t0

    def __call__(self, left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, float]:
        """``left``/``right`` ``[H, W, 3]`` -> ``(disp float32 [H, W], seconds)``; without
        ``retime`` a first call's seconds include compiling. The model's ValueError
        (bad input, memory limit) passes through."""
        if left.shape[:2] in self.refused:
            raise ValueError(self.refused[left.shape[:2]])
        key = self.padded_shape(*left.shape[:2])
        first = key not in self.compile_s
        if first and self.log is not None:
            self.log(f"compiling for {key[0]} x {key[1]} (padded) ...")
        disp, dt = self._predict(left, right)
        if not first:
            self.times.append(dt)
            return disp, dt
        self.compile_s[key] = dt
        if self.log is not None:
            self.log(f"compiled and ran the first pair at {key[0]} x {key[1]} in {dt:.1f} s")
        if not self.retime:
            return disp, dt
        disp, dt = self._predict(left, right)
        self.times.append(dt)
        return disp, dt

    def compiled_total(self) -> float:
        """Seconds spent in first calls (compiling) so far."""
        return sum(self.compile_s.values())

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


@dataclass(frozen=True)
class ImageEval:
    """One evaluated image.

    ``pred`` is the float32 ``[H, W]`` disparity, ``seconds`` the call's time,
    ``compile_seconds`` the part of it spent compiling a new shape, ``result``
    the protocol's scores (None where the sample has no ground truth) and
    ``finite`` whether every predicted pixel is finite (a non-finite
    prediction is scored as infinite error inside the mask).
    """

    index: int
    sample: Sample
    pred: np.ndarray
    seconds: float
    compile_seconds: float
    result: metrics.ImageResult | None
    finite: bool


def protocol_threshold(dataset_name: str) -> float:
    """The Bad threshold (px) of a benchmark of the protocol registry."""
    from .protocol import eval_config

    return eval_config(dataset_name).threshold


def evaluate(model, dataset: Sequence[Sample], *, iters: int | None = None, threshold: float | None = None,
             max_disp: float | None = None, indices: Iterable[int] | None = None, runner: Runner | None = None,
             scores: metrics.MetricAccumulator | None = None,
             on_bad: Callable[[int, ValueError], None] | None = None) -> Iterator[ImageEval]:
    """Predict and score each sample of ``dataset`` (``dataset[i]`` is a ``Sample``).

    Parameters
    ----------
    threshold : float, optional
        Bad threshold in px; default the protocol's for ``dataset.name``.
    max_disp : float, optional
        Ground truth at or above is not scored; default the protocol's
        (:func:`metrics.protocol_max_disp` of the model's range).
    indices : iterable of int, optional
        The samples to run (default all, in order).
    runner : Runner, optional
        Predicts and times (default ``Runner(model, iters, retime=False)``).
    scores : MetricAccumulator, optional
        Each scored result is also recorded there (for the summary).
    on_bad : callable, optional
        Called with ``(index, error)`` for a sample that cannot be read or
        predicted (a ValueError: unreadable file, size mismatch, refused size);
        the loop goes on. Without it the error propagates.

    Yields
    ------
    ImageEval
        One per sample run, in order.
    """
    if threshold is None:
        threshold = protocol_threshold(dataset.name)
    if max_disp is None:
        max_disp = metrics.protocol_max_disp(getattr(getattr(model, "config", None), "max_disp", None))
    if runner is None:
        runner = Runner(model, iters, retime=False)
    for i in range(len(dataset)) if indices is None else indices:
        try:
            s = dataset[i]
            before = runner.compiled_total()
            pred, seconds = runner(s.left, s.right)
        except ValueError as e:
            if on_bad is None:
                raise
            on_bad(i, e)
            continue
        result = None
        if s.disp is not None:
            result = metrics.image_metrics(pred, s.disp, s.valid, threshold, max_disp, name=s.name)
            if scores is not None:
                scores.record(result)
        yield ImageEval(i, s, pred, seconds, runner.compiled_total() - before, result,
                        bool(np.isfinite(pred).all()))
