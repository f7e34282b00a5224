"""Grow a trained model into a wider config without changing what it computes.

`widen(params, old_cfg, new_cfg)` embeds every tensor of the narrow model in the
wider one (net2net-style): a layer's old output channels keep their weights, its new
output channels get a fresh random init, and the weights that read a new input
channel start at zero, so the new channels exist but nothing downstream sees them yet;
training opens them. Where a tensor's channels are a concatenation (the stereo
descriptor's input: features then stem) each block is embedded on its own.

Two places are not plain embeddings:

* The matching descriptor (`desc`) feeds the group-wise correlation, whose groups are
  contiguous channel blocks. Its old channel j (group j // g_old, slot j % g_old) goes
  to slot j % g_old of the same group in the wider layout, so every old group keeps
  its pairs; the new slots get small weights (`eps` of a fresh init), which add only
  eps^2 to the correlations. A group's mean then runs over more channels; the volume's
  first 3-D conv (no bias) is scaled by the same factor, so its input to the instance
  norm is unchanged, and the all-pairs correlation (a plain sum) gains only the eps^2
  terms.
* The superpixel branch reads the descriptor, so its input rows follow the same map.

The result matches the narrow model's disparity to a small fraction of a pixel
(tests/test_widen.py); only the shapes of `feat_dim` and `stem_dim` may grow.

``python -m train.widen CKPT --preset P --out OUT.safetensors [--seed S]`` writes the
grown weights as a checkpoint of preset P (CKPT's max_disp), what `--widen` with the same
seed trains from: the start to average a widened run with (`python -m train.average`).
Exit status: 0 written; 2 bad command line or weights that cannot grow into P (one line).
"""
from __future__ import annotations

import math
import sys
from pathlib import Path
from typing import Dict, Sequence, Tuple

import numpy as np

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from ps_jax.config import PromptStereoConfig
from ps_jax.convert import weight_fields
from ps_jax.tree import flatten, unflatten

WIDENABLE = ("feat_dim", "stem_dim")  # the config fields widen() can grow
CORR_STEM = "hourglass/corr_stem/conv/kernel"  # the first conv over the group-wise volume


def _blocks(old: Sequence[int], new: Sequence[int]) -> np.ndarray:
    """Concatenated blocks of widths old[i] -> new[i]: old index -> new index."""
    out, o = [], 0
    for a, b in zip(old, new):
        out.extend(range(o, o + a))
        o += b
    return np.asarray(out, np.int64)


def _group_slots(c_old: int, c_new: int, groups: int) -> np.ndarray:
    """Descriptor channel map that keeps each correlation group's old channels in that group."""
    g_old, g_new = c_old // groups, c_new // groups
    j = np.arange(c_old)
    return (j // g_old) * g_new + j % g_old


def _channel_maps(old: PromptStereoConfig, new: PromptStereoConfig) -> Dict[str, Tuple[str, np.ndarray]]:
    """{layer path: (axis "in" | "out", old -> new index map)} for the tensors that are
    not corner embeddings."""
    f_o, f_n, s_o, s_n = old.feat_dim, new.feat_dim, old.stem_dim, new.stem_dim
    desc = _group_slots(f_o[0], f_n[0], old.gwc_group)
    cat0 = _blocks((f_o[0], s_o[1]), (f_n[0], s_n[1]))  # cat(feats[0], stems[1])
    maps = {
        "desc_0/conv": ("in", cat0),
        "desc_1": ("out", desc),
        "spx_4_0/conv": ("in", desc),
        "spx_2/conv2/conv": ("in", _blocks((s_o[0], s_o[0]), (s_n[0], s_n[0]))),  # cat(deconv, stem_0)
    }
    for i in range(4):  # cnet_i reads cat(feats[i], stems[i + 1])
        maps[f"cnet_{i}_0/conv"] = ("in", _blocks((f_o[i], s_o[i + 1]), (f_n[i], s_n[i + 1])))
    return maps


def _embed(old: np.ndarray, shape: Tuple[int, ...], in_map, out_map, out_fill: np.ndarray,
           is_kernel: bool) -> np.ndarray:
    """Place `old` in a tensor of `shape`: new output channels from `out_fill`, new input
    channels 0 (kernels `[k..., in, out]`; 1-D biases: output axis only)."""
    out = np.array(out_fill, np.float32)
    if not is_kernel:
        out[out_map] = old
        return out
    new_in = np.ones(shape[-2], bool)
    new_in[in_map] = False
    out[..., new_in, :] = 0.0  # nothing reads a new input channel yet
    out[..., in_map[:, None], out_map[None, :]] = old
    return out


def widen(params, old_cfg: PromptStereoConfig, new_cfg: PromptStereoConfig, seed: int = 0,
          eps: float = 0.05) -> Dict:
    """Narrow `params` (of `old_cfg`) -> params of `new_cfg` that compute the same
    disparity up to eps^2 terms. Only `feat_dim` and `stem_dim` may differ, and only
    grow; the descriptor's groups must stay `gwc_group` groups. A ValueError names
    any other difference."""
    from ps_jax.model import param_shapes

    have, want = weight_fields(old_cfg), weight_fields(new_cfg)
    diff = [k for k in have if k not in WIDENABLE and have[k] != want[k]]
    if diff:
        raise ValueError(f"widen() grows only {', '.join(WIDENABLE)}; the configs also differ in {', '.join(diff)}")
    for name in WIDENABLE:
        a, b = getattr(old_cfg, name), getattr(new_cfg, name)
        if len(a) != len(b) or any(y < x for x, y in zip(a, b)):
            raise ValueError(f"widen() only grows {name}: {a} -> {b}")
    old_flat = {"/".join(k): np.asarray(v, np.float32) for k, v in flatten(params).items()}
    new_shapes = {"/".join(k): tuple(v.shape) for k, v in flatten(param_shapes(new_cfg)).items()}
    if set(old_flat) != set(new_shapes):
        raise ValueError(f"the two configs have other tensors: {sorted(set(old_flat) ^ set(new_shapes))[:5]}")
    maps = _channel_maps(old_cfg, new_cfg)
    rng = np.random.default_rng([seed, 0x57d])
    # the group mean over g_new instead of g_old channels, undone before the norm
    old_flat[CORR_STEM] = old_flat[CORR_STEM] * (new_cfg.feat_dim[0] / old_cfg.feat_dim[0])
    out = {}
    for path in sorted(new_shapes):
        shape, old = new_shapes[path], old_flat[path]
        if old.shape == shape and path.rsplit("/", 1)[0] not in maps:
            out[path] = old
            continue
        layer, leaf = path.rsplit("/", 1)
        if old.ndim != len(shape):
            raise ValueError(f"{path}: {old.shape} cannot grow into {shape}")
        axis, idx = maps.get(layer, (None, None))
        is_kernel = leaf == "kernel"
        if not (is_kernel or (leaf == "bias" and old.ndim == 1)):
            raise ValueError(f"{path}: only conv kernels and biases can grow ({old.shape} -> {shape})")
        n_in = old.shape[-2] if is_kernel else 0
        in_map = idx if axis == "in" else np.arange(n_in)
        out_map = idx if axis == "out" else np.arange(old.shape[-1])
        bound = 1.0 / math.sqrt(max(1, (shape[-2] if is_kernel else shape[-1]) * math.prod(shape[:-2])))
        fill = rng.uniform(-bound, bound, shape).astype(np.float32)  # drawn for biases too: one stream order
        if axis == "out":  # the descriptor's new slots: small, so the correlations barely move
            fill *= eps
        if not is_kernel:
            fill[:] = 0.0  # a new output's bias starts at 0
        out[path] = _embed(old, shape, in_map, out_map, fill, is_kernel)
    return unflatten({tuple(k.split("/")): v for k, v in out.items()})


def main(argv=None) -> int:
    from train.starts import write_start

    def grow(params, src_cfg, want, seed):
        return widen(params, src_cfg, want, seed=seed), f"grown from {src_cfg.feat_dim} / {src_cfg.stem_dim} (seed {seed})"

    return write_start(argv, "python -m train.widen", __doc__.split("\n\n")[0], grow,
                       "the wider preset to grow into, e.g. tiny-wider", "the new channels' fresh init (a run's --seed)")


if __name__ == "__main__":
    sys.exit(main())
