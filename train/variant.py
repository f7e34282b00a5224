"""Start a model variant from a checkpoint of another variant of the same widths.

`carry_over(src, fresh)` keeps every tensor the two param trees share (same path, same
shape), keeps `fresh`'s initialisation where only the new variant has a tensor (e.g. the
fusion's confidence head when going from fusion "none" to "aif"), and drops what only
the source has (that head the other way). A shared path with another shape is refused:
that is another width, which `train/widen.py` grows.

``python -m train.variant CKPT --preset P --out OUT.safetensors [--seed S]`` writes that
start as a checkpoint of preset P (CKPT's max_disp), the weights `--init_variant` trains
from: the one to average a run with (`python -m train.average`).

Exit status: 0 written; 2 bad command line or a checkpoint of another width (one line).
"""
from __future__ import annotations

import sys
from pathlib import Path
from typing import Dict, List, Tuple

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np

from ps_jax.tree import flatten, unflatten


class AnotherWidth(ValueError):
    """The checkpoint shares a tensor path with the variant at another shape."""


def carry_over(src, fresh) -> Tuple[dict, Dict[str, List[str]]]:
    """(src params, fresh params of the new variant) -> (params, {"dropped": [...], "new": [...]}),
    the lists naming the param paths ("a/b/kernel") that were dropped from src or left fresh."""
    s, f = flatten(src), flatten(fresh)
    name = "/".join
    bad = [f"{name(k)}: checkpoint {np.shape(s[k])}, variant {np.shape(f[k])}"
           for k in sorted(s.keys() & f.keys()) if np.shape(s[k]) != np.shape(f[k])]
    if bad:
        raise AnotherWidth("the checkpoint is another width, not only another variant: " + "; ".join(bad))
    out = {k: (s[k] if k in s else v) for k, v in f.items()}
    report = {"dropped": sorted(name(k) for k in s.keys() - f.keys()),
              "new": sorted(name(k) for k in f.keys() - s.keys())}
    return unflatten(out), report


def start_from(path, cfg, seed: int = 0):
    """A checkpoint -> (params of `cfg`'s variant, carry_over's report, the checkpoint's own
    config, its kind): what `--init_variant` trains from and this command writes. The
    fresh tensors are `init_params(cfg, seed)`'s (the range does not change any shape)."""
    from ps_jax import convert
    from ps_jax.model import init_params

    params, src_cfg, kind = convert.load_params(path, seed=seed)
    params, report = carry_over(params, init_params(cfg, seed))
    return params, report, src_cfg, kind


def main(argv=None) -> int:
    from ps_jax.model import init_params
    from train.starts import write_start

    def carry(params, src_cfg, want, seed):
        params, report = carry_over(params, init_params(want, seed))
        dropped, new = report["dropped"], report["new"]
        return params, (f"dropped {len(dropped)} tensors{': ' + ', '.join(dropped) if dropped else ''}; "
                        f"{len(new)} fresh{': ' + ', '.join(new) if new else ''}")

    return write_start(argv, "python -m train.variant", __doc__.split("\n\n")[0], carry,
                       "the variant to write, e.g. tiny-wide-nofusion", "the fresh init of the tensors only the variant has")


if __name__ == "__main__":
    sys.exit(main())
