"""The key layout between PyTorch state_dicts and Flax params (no file reading:
that is `convert.py`).

One rule table maps a state_dict key to a Flax path: dotted names with the
Sequential/ModuleList indices merged into the preceding name (`stem.0.1.conv.weight`
-> `stem_0_1/conv/kernel`), `weight` -> `kernel` (LayerNorm: `scale`), and a layout
transform chosen by tensor rank and by whether the module is a transposed conv (read
off the model definition).
Loading is strict: missing, unexpected and mis-shaped tensors are listed together.
"""
from __future__ import annotations

import re
from typing import Dict, Mapping, Tuple

import jax
import numpy as np

from . import tree

_LN = re.compile(r"(^|\.)(norm|norm1|norm2)\.weight$")


class CheckpointError(ValueError):
    """A checkpoint that does not fit the model; the message lists every problem."""


def torch_key_to_path(key: str) -> Tuple[str, ...]:
    parts = key.split(".")
    path = []
    for p in parts:
        if p.isdigit() and path:
            path[-1] = f"{path[-1]}_{p}"
        else:
            path.append(p)
    if path[-1] == "weight":
        path[-1] = "scale" if _LN.search(key) else "kernel"
    return tuple(path)


# Original module names that themselves end in _<digits> (not Sequential indices).
_NATIVE = re.compile(r"^(agg_\d+|spx_\d+|feature_att(?:_up)?_\d+)((?:_\d+)*)$")
_INDEXED = re.compile(r"^(.*?)((?:_\d+)+)$")


def path_to_torch_key(path: Tuple[str, ...]) -> str:
    out = []
    for p in path:
        m = _NATIVE.match(p) or _INDEXED.match(p)
        if m:
            out.append(m.group(1))
            out.extend(i for i in m.group(2).split("_") if i)
        else:
            out.append(p)
    if out[-1] in ("kernel", "scale"):
        out[-1] = "weight"
    return ".".join(out)


# The torch keys of the kernels that belong to a transposed convolution (torch layout
# `[in, out, k...]` instead of `[out, in, k...]`): every `layers.ConvTranspose` of the
# model. A table, not a trace of the model at each load (seconds per process);
# tests/test_convert.py checks it against the ConvTranspose modules that the Flax init
# of every preset and variant runs.
TRANSPOSED_CONV_KEYS = frozenset({
    "fnet.feat_transfer.conv_up_8x.weight", "fnet.feat_transfer.conv_up_16x.weight",
    "fnet.feat_transfer.conv_up_32x.weight",
    "fnet.mono_head.resize_layers.0.weight", "fnet.mono_head.resize_layers.1.weight",
    "fnet.stereo_head.resize_layers.0.weight", "fnet.stereo_head.resize_layers.1.weight",
    "hourglass.conv1_up.conv.weight", "hourglass.conv2_up.conv.weight", "hourglass.conv3_up.conv.weight",
    "spx.weight", "spx_2.conv1.conv.weight",
})


def transposed_conv_keys() -> frozenset:
    """`TRANSPOSED_CONV_KEYS` (a function, so a test can swap the set)."""
    return TRANSPOSED_CONV_KEYS


def _to_flax(key: str, w: np.ndarray) -> np.ndarray:
    if not key.endswith("weight") or w.ndim == 1:
        return w
    if w.ndim == 2:
        return w.T
    spatial = tuple(range(2, w.ndim))
    if key in transposed_conv_keys():
        return w.transpose(spatial + (0, 1))
    return w.transpose(spatial + (1, 0))


def _to_torch(key: str, w: np.ndarray) -> np.ndarray:
    if not key.endswith("weight") or w.ndim == 1:
        return w
    if w.ndim == 2:
        return w.T
    n = w.ndim - 2
    if key in transposed_conv_keys():
        return w.transpose((n, n + 1) + tuple(range(n)))
    return w.transpose((n + 1, n) + tuple(range(n)))


def _shape(s) -> str:
    return str(tuple(int(d) for d in s))


def _shape_of(state: Mapping, key: str) -> tuple:
    """A tensor's shape without reading it where the mapping can tell (`shape(key)`)."""
    return tuple(state.shape(key)) if hasattr(state, "shape") else tuple(np.shape(state[key]))


def check_fits(state: Mapping, reference: Mapping) -> None:
    """Raise CheckpointError naming every missing, unexpected and mis-shaped key (with
    its shape) of a torch state_dict against `reference` (a param tree or a tree of
    ShapeDtypeStructs); only the shapes are looked at."""
    ref = tree.flatten(reference)
    ref_keys = {path_to_torch_key(p): p for p in ref}
    missing = [k for k in ref_keys if k not in state]
    unexpected = [k for k in state if k not in ref_keys]
    bad = []
    for key in state:
        if key not in ref_keys:
            continue
        have = _shape_of(state, key)
        # the layout change on a zero-stride stand-in: no tensor is read or allocated
        if tuple(_to_flax(key, np.broadcast_to(np.float32(0), have)).shape) != tuple(ref[ref_keys[key]].shape):
            want = _to_torch(key, np.broadcast_to(np.float32(0), ref[ref_keys[key]].shape)).shape
            bad.append(f"{key}: checkpoint {_shape(have)}, model expects {_shape(want)}")
    if missing or unexpected or bad:
        lines = []
        if missing:
            lines.append(f"{len(missing)} missing: " + ", ".join(
                f"{k} {_shape(_to_torch(k, np.broadcast_to(np.float32(0), ref[ref_keys[k]].shape)).shape)}"
                for k in missing))
        if unexpected:
            lines.append(f"{len(unexpected)} unexpected: " + ", ".join(
                f"{k} {_shape(_shape_of(state, k))}" for k in unexpected))
        if bad:
            lines.append(f"{len(bad)} mis-shaped: " + "; ".join(bad))
        raise CheckpointError("checkpoint does not fit the model: " + " | ".join(lines))


def state_dict_to_params(state: Mapping[str, np.ndarray], reference: Mapping) -> Dict:
    """torch state_dict (numpy arrays) -> Flax params, strictly against `reference`
    (a param tree or a tree of ShapeDtypeStructs of the target config): `check_fits`
    first, so a checkpoint that does not fit is refused before any tensor is converted."""
    check_fits(state, reference)
    ref = tree.flatten(reference)
    ref_keys = {path_to_torch_key(p): p for p in ref}
    out = {}
    for key in state:
        # straight into a device array, the numpy copy dropped at once; made contiguous in
        # numpy first: jnp.asarray of a transposed view compiles a transpose per shape
        # (about 0.5 MB of resident executable each, 100 MB for the small preset)
        out[ref_keys[key]] = jax.device_put(np.ascontiguousarray(_to_flax(key, np.asarray(state[key], np.float32))))
    return tree.unflatten(out)


def params_to_state_dict(params: Mapping) -> Dict[str, np.ndarray]:
    """Flax params -> torch state_dict layout (numpy), in the original key names."""
    return {path_to_torch_key(p): np.ascontiguousarray(_to_torch(path_to_torch_key(p), np.asarray(v)))
            for p, v in tree.flatten(params).items()}
