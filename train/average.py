"""Average the weights of checkpoints of one lineage (weight-space ensembling).

``python -m train.average A.safetensors B.safetensors [...] --out OUT.safetensors [--weights 0.5 0.5]``

A run fine-tuned on new scenes forgets some of what its starting weights knew; the
average of the two keeps much of both (weight-space ensembling of a fine-tuned model
with its start, as in Wortsman et al., "Robust fine-tuning of zero-shot models", CVPR
2022). It is only meaningful between checkpoints where one was trained from the other:
the same config, the same tensors. Any PromptStereo checkpoint `load_params` reads is
accepted (not a Depth Anything V2 one: its stereo half is not trained weights); the
result is a ps-jax .safetensors export (with its config) or a torch .pth.

Exit status: 0 written; 2 bad command line or checkpoints that do not match (one line).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Sequence

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np

from ps_jax.convert import config_to_json, load_params, save_torch
from ps_jax.tree import flatten, unflatten


class AverageError(ValueError):
    """Checkpoints that cannot be averaged, or weights that make no average."""


def average_params(trees: Sequence[dict], weights: Sequence[float] | None = None) -> dict:
    """Weighted mean of param trees with the same leaves; float32 leaves, summed in float64.

    weights: one per tree, >= 0, not all 0 (normalised to sum 1); default equal.
    """
    if len(trees) < 2:
        raise AverageError(f"need at least two checkpoints to average, got {len(trees)}")
    w = np.full(len(trees), 1.0 / len(trees)) if weights is None else np.asarray(weights, np.float64)
    if w.shape != (len(trees),):
        raise AverageError(f"{len(w)} weights for {len(trees)} checkpoints")
    if not np.all(np.isfinite(w)) or (w < 0).any() or w.sum() <= 0:
        raise AverageError(f"weights must be finite, >= 0 and not all 0, got {list(map(float, w))}")
    w = w / w.sum()
    flats = [flatten(t) for t in trees]
    for i, f in enumerate(flats[1:], 1):
        for key in sorted(set(flats[0]) ^ set(f)):
            where = "the first" if key in flats[0] else f"checkpoint {i + 1}"
            raise AverageError(f"tensor {'/'.join(key)} is only in {where}")
        for key, v in f.items():
            if np.shape(v) != np.shape(flats[0][key]):
                raise AverageError(f"tensor {'/'.join(key)}: shape {tuple(np.shape(flats[0][key]))} in the first, "
                                   f"{tuple(np.shape(v))} in checkpoint {i + 1}")
    out = {}
    for key in flats[0]:
        acc = sum(wi * np.asarray(f[key], np.float64) for wi, f in zip(w, flats))
        out[key] = acc.astype(np.float32)
    return unflatten(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m train.average", description=__doc__.split("\n\n")[0])
    ap.add_argument("checkpoints", nargs="+", type=Path, help="two or more checkpoints of one config")
    ap.add_argument("--out", type=Path, required=True, help=".safetensors (with the config) or .pth")
    ap.add_argument("--weights", type=float, nargs="+", default=None, help="one per checkpoint (default: equal)")
    a = ap.parse_args(argv)
    try:
        if a.out.suffix not in (".safetensors", ".pth"):
            raise AverageError(f"--out {a.out}: expected a .safetensors or .pth file name")
        out = a.out.resolve()
        for c in a.checkpoints:
            if c.resolve() == out:
                raise AverageError(f"--out {a.out} is one of the inputs; the average never replaces a checkpoint")
        loaded = [load_params(c) for c in a.checkpoints]
        for c, (_, _, kind) in zip(a.checkpoints, loaded):
            if kind == "dav2":  # its stereo half would be a fresh random init, not trained weights
                raise AverageError(f"{c}: a Depth Anything V2 checkpoint, not PromptStereo weights; only "
                                   "trained checkpoints of one lineage average")
        cfg = loaded[0][1]
        for c, (_, other, _) in zip(a.checkpoints[1:], loaded[1:]):
            if config_to_json(other) != config_to_json(cfg):
                raise AverageError(f"{c}: another config than {a.checkpoints[0]}'s; only checkpoints of one "
                                   "config average")
        params = average_params([p for p, _, _ in loaded], a.weights)
    except (ValueError, OSError) as e:  # AverageError and CheckpointError are ValueErrors
        print(f"train.average: {e}", file=sys.stderr)
        return 2
    save_torch(a.out, params, cfg=cfg)
    print(f"wrote {a.out}: the average of {len(loaded)} checkpoints")
    return 0


if __name__ == "__main__":
    sys.exit(main())
