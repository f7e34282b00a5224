"""Score checkpoints on the held-out synthetic pairs the default weights are chosen on.

``python -m train.heldout A.safetensors [B.safetensors ...] [--sets floor-256 real-240 ...]``

Every set is rendered by ``SyntheticStereo`` from a seed no training run drew its scenes
from (each run trains on seed s and validates on s + 1; these are those validation seeds
and sets made for the comparisons in the README), so the numbers are reproducible on any
machine. A set's pixels are pooled: EPE = the sum of |error| over the sum of valid
pixels, Bad-2 the share of them off by more than 2 px (each pair scored by
``ps_jax.metrics.image_metrics``: its mask, the ground truth at or above the protocol's
limit, 192 or the model's larger range, left out). The pairs run at the default weights'
input scale and range (``ps_jax.api.DEFAULT_WEIGHTS_INPUT_SCALE``, ``..._MAX_DISP``: 1.25,
160), 16 iterations, unless told otherwise. ``--dense`` scores every pixel, the occluded
ones (hidden in the right view or outside it) too, as a real benchmark's "all" mask does;
the scenes are the same.

Prints one markdown row per checkpoint (EPE px / Bad-2 % per set) and, with more than one
set, an "all" column: each figure averaged over the sets weighted by their pairs (the
figure the default weights are chosen by, `pooled`).
Exit status: 0 done; 2 bad command line or a checkpoint that does not load.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
from pathlib import Path
from typing import Sequence, Tuple

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


@dataclasses.dataclass(frozen=True)
class HeldOut:
    """A held-out synthetic set: ``seeds`` (one ``SyntheticStereo`` each, ``pairs`` pairs
    per seed, pooled together), the scene style, size ``[H, W]`` and disparity range."""

    style: str
    seeds: Tuple[int, ...]
    pairs: Tuple[int, ...]
    size: Tuple[int, int]
    max_disp: float

    @property
    def n(self) -> int:
        return sum(self.pairs)


SETS = {
    # the validation pairs of tiny-wide-settle (seed 2800), tiny-wide-mix (2900) and tiny-wide-big (3000)
    "floor-256": HeldOut("floor", (2801,), (16,), (256, 512), 115.0),
    "mix-256": HeldOut("floor+real", (2901,), (16,), (256, 512), 115.0),
    "mix-320": HeldOut("floor+real", (3001,), (16,), (320, 640), 115.0),  # tiny-wide-big's (seed 3000)
    # near a quarter-size Middlebury pair (500x741): for the input scale, made for no run
    "mix-480": HeldOut("floor+real", (3201,), (16,), (480, 736), 115.0),
    "floor-192": HeldOut("floor", (2701,), (24,), (192, 384), 90.0),
    "holes-192": HeldOut("holes", (2501,), (24,), (192, 384), 90.0),
    "far-192": HeldOut("far", (2301,), (32,), (192, 384), 90.0),
    "real-256": HeldOut("real", (1701,), (24,), (256, 512), 115.0),
    # the 112 earlier (seeds 901, 801, 701, 1001, 1101) and 128 newer "real" pairs
    "real-240": HeldOut("real", (901, 801, 701, 1001, 1101, 1301, 1401, 1501, 1601),
                        (16, 16, 16, 32, 32, 32, 32, 32, 32), (192, 384), 90.0),
}
DEFAULT_SETS = ("floor-256", "floor-192", "holes-192", "far-192", "real-256", "real-240")


def pairs(spec: HeldOut, dense: bool = False):
    """-> iterator of (left uint8 [H, W, 3], right, gt float32 [H, W], valid float32 [H, W], 1 where scored:
    the visible pixels, or with ``dense`` every pixel)."""
    from train.data.synthetic import SyntheticStereo

    for seed, n in zip(spec.seeds, spec.pairs):
        ds = SyntheticStereo(*spec.size, max_disp=spec.max_disp, length=n, seed=seed, photos="skimage",
                             photo_prob=0.6, style=spec.style, dense=dense)
        for s in ds.samples():
            yield s.left, s.right, s.disp, s.valid


def score(model, spec: HeldOut, iters: int = 16, threshold: float = 2.0, dense: bool = False):
    """Pooled (EPE px, Bad-threshold %) of ``model`` over the set: each pair scored by
    ``ps_jax.metrics.image_metrics`` (its mask, the protocol's limit for the model's range),
    weighted by its valid pixels (with ``dense``, every pixel is valid)."""
    from ps_jax.metrics import image_metrics, protocol_max_disp

    limit = protocol_max_disp(getattr(getattr(model, "config", None), "max_disp", None))
    results = [image_metrics(model.predict(left, right, iters=iters), gt, valid, threshold, limit)
               for left, right, gt, valid in pairs(spec, dense)]
    n = sum(r.valid_pixels for r in results)
    epe = math.fsum(r.epe * r.valid_pixels for r in results if r.valid_pixels) / n
    bad = math.fsum(r.bad * r.valid_pixels for r in results if r.valid_pixels) / n
    return epe, bad


def pooled(cells: Sequence[Tuple[float, float]], sets: Sequence[str]) -> Tuple[float, float]:
    """(EPE, Bad-2) per set -> their means weighted by each set's pairs (a pair counts
    once whatever its size, so the 240 small "real" pairs weigh what their number says)."""
    w = [SETS[s].n for s in sets]
    return tuple(math.fsum(c[i] * n for c, n in zip(cells, w)) / sum(w) for i in (0, 1))


def main(argv: Sequence[str] | None = None) -> int:
    from ps_jax.api import DEFAULT_WEIGHTS_INPUT_SCALE, DEFAULT_WEIGHTS_MAX_DISP

    ap = argparse.ArgumentParser(prog="python -m train.heldout", description=__doc__.split("\n\n")[0])
    ap.add_argument("checkpoints", nargs="+", type=Path)
    ap.add_argument("--sets", nargs="+", default=list(DEFAULT_SETS), choices=sorted(SETS))
    ap.add_argument("--input-scale", type=float, default=DEFAULT_WEIGHTS_INPUT_SCALE)
    ap.add_argument("--max-disp", type=int, default=DEFAULT_WEIGHTS_MAX_DISP)
    ap.add_argument("--iters", type=int, default=16)
    ap.add_argument("--dense", action="store_true", help="score every pixel, occluded ones too (default: the visible ones)")
    a = ap.parse_args(argv)

    import ps_jax

    everything = [f"all ({sum(SETS[s].n for s in a.sets)})"] if len(a.sets) > 1 else []
    print("| checkpoint | " + " | ".join([f"{s} ({SETS[s].n})" for s in a.sets] + everything) + " |")
    print("|---" * (len(a.sets) + len(everything) + 1) + "|")
    for path in a.checkpoints:
        try:
            model = ps_jax.load_model(path, max_disp=a.max_disp, input_scale=a.input_scale)
        except (OSError, ValueError, KeyError) as e:
            print(f"heldout: {path}: {e}", file=sys.stderr)
            return 2
        cells = []
        for s in a.sets:  # each set on stderr as it is done: a row of 7 sets takes minutes
            cells.append(score(model, SETS[s], a.iters, dense=a.dense))
            print(f"{path.name} {s}: {cells[-1][0]:.3f} / {cells[-1][1]:.3f}", file=sys.stderr, flush=True)
        if everything:
            cells.append(pooled(cells, a.sets))
        print(f"| {path.name} | " + " | ".join(f"{epe:.2f} / {b:.2f}" for epe, b in cells) + " |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
