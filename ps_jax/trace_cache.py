"""Traces kept between processes, beside the compilation cache.

With jax's persistent compilation cache a second process no longer compiles, but it
still traces: the Flax init that tells which parameter shapes a checkpoint must hold
(about 2.5 s for the tiny preset on a 2-core CPU) and the inference program of each
padded shape (about 2 s more). When the compilation cache is ps-jax's own
(`ps_jax.compile_cache`, on by default for `load_model` and the CLI), both are kept
in `<user cache>/ps-jax/traces`:

- `shapes-<key>.json`: `model.param_shapes(cfg)` as {"a/b/kernel": [shape, dtype]}.
- `predict-<key>.bin`: `jax.export` of `api._predict` for one config, parameter
  layout and padded input shape (the iteration count and tolerance stay arguments);
  `predict-backbone-<key>.bin` and `predict-rest-<key>.bin` where DINOv2 compiles as
  a program of its own (`xla_options.backbone_options`).

The key hashes everything a trace depends on: the config, the shapes and dtypes of
the parameters and inputs, the versions of jax, jaxlib and flax, the jax options
that change a trace (x64, default matmul precision, PS_JAX_WINOGRAD), the backend, and the source of
this package, so any edit of the model makes new entries. Entries are written whole
(a temporary file renamed into place), so processes may share the folder; an entry
that does not read back is traced again and rewritten. A user who set their own
jax cache folder, or turned the cache off, gets no trace cache.
"""
from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
from importlib import metadata
from pathlib import Path
from typing import Callable, Optional

import jax
import numpy as np

from . import compile_cache, fileio, tree, winograd, xla_options


def folder() -> Optional[Path]:
    """`<user cache>/ps-jax/traces` while jax's compilation cache is ps-jax's own, else None."""
    default = compile_cache.default_cache_dir()
    if compile_cache.active_cache_dir() != default:  # None, or a folder of the user's
        return None
    return default.parent / "traces"


@functools.lru_cache(maxsize=1)
def _source_digest() -> str:
    """sha256 over this package's Python sources (path and bytes, sorted)."""
    root = Path(__file__).resolve().parent
    h = hashlib.sha256()
    for p in sorted(root.rglob("*.py")):
        h.update(str(p.relative_to(root)).encode() + b"\0" + p.read_bytes() + b"\0")
    return h.hexdigest()


def _versions() -> dict:
    out = {}
    for dist in ("jax", "jaxlib", "flax"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:  # pragma: no cover
            out[dist] = None
    return out


def key(kind: str, **fields) -> str:
    """A hex digest of `fields` plus what every trace depends on."""
    payload = dict(fields, kind=kind, source=_source_digest(), versions=_versions(), winograd=winograd.enabled(),
                   backend=jax.default_backend(), x64=bool(jax.config.jax_enable_x64),
                   precision=str(jax.config.jax_default_matmul_precision))
    return hashlib.sha256(json.dumps(payload, sort_keys=True, default=str).encode()).hexdigest()[:32]


def _read(path: Path) -> Optional[bytes]:
    try:
        return path.read_bytes()
    except OSError:
        return None


def _write(path: Path, data: bytes) -> None:
    try:
        fileio.write_bytes(path, data)
    except OSError:
        pass  # an unwritable cache only costs the trace next time


def param_shapes(cfg, height: int = 64, width: int = 128):
    """`model.param_shapes(cfg, height, width)`, read from the trace cache when it
    holds them (and written there after a trace). Only a miss imports the model
    (and with it Flax)."""
    def traced(*args):
        from .model import param_shapes
        return param_shapes(*args)

    d = folder()
    if d is None:
        return traced(cfg, height, width)
    path = d / f"shapes-{key('shapes', cfg=dataclasses.asdict(cfg), height=height, width=width)}.json"
    raw = _read(path)
    if raw is not None:
        try:
            flat = json.loads(raw)
            return tree.unflatten(
                {tuple(k.split("/")): jax.ShapeDtypeStruct(tuple(s), np.dtype(t)) for k, (s, t) in flat.items()})
        except (ValueError, TypeError, AttributeError):
            pass  # garbled (or valid JSON of another shape): trace again and rewrite
    shapes = traced(cfg, height, width)
    flat = {"/".join(k): [list(v.shape), np.dtype(v.dtype).name]
            for k, v in tree.flatten(shapes).items()}
    _write(path, json.dumps(flat).encode())
    return shapes


def _avals(params):
    leaves, treedef = jax.tree_util.tree_flatten(params)
    return treedef, tuple((tuple(np.shape(x)), np.dtype(x.dtype).name) for x in leaves)


def predict_program(cfg, params, left) -> Callable:
    """The inference for `api._predict`'s arguments `(params, left, right, iters
    int32, tol float32)` (`params` may be the tree's ShapeDtypeStructs: only its
    shapes and dtypes are read): when the trace cache is on, the exported program compiled
    ahead of the call (loaded from the compilation cache when it holds it), else
    `api.jitted_predict`; both compiled with `xla_options.compiler_options(cfg)`, and
    where `xla_options.backbone_options(cfg)` says so, DINOv2 first as a program of its own."""
    if folder() is None:
        from .api import jitted_predict
        return jitted_predict(cfg)
    treedef, avals = _avals(params)
    fields = (cfg, treedef, avals, tuple(left.shape), np.dtype(left.dtype).name)
    options, backbone_options = xla_options.compiler_options(cfg), xla_options.backbone_options(cfg)
    if backbone_options is None:
        return _exported_program(*fields, options)
    backbone = _exported_program(*fields, backbone_options, "backbone")
    rest = _exported_program(*fields, options, "rest")

    def run(params, left, right, iters, tol):
        return rest(params, left, right, iters, tol, backbone(params, left, right))

    return run


@functools.lru_cache(maxsize=32)
def _exported_program(cfg, treedef, avals, shape, dtype, options=(), part="whole") -> Callable:
    """One program of the inference, exported (or read back) and compiled: "whole"
    (`api._predict`), or "backbone" (`api._backbone_fn`) and "rest" (`_predict_fn`
    taking the backbone's output)."""
    from .api import _backbone_fn, _predict, _predict_fn

    kind = "predict" if part == "whole" else f"predict-{part}"
    path = folder() / f"{kind}-{key(kind, cfg=dataclasses.asdict(cfg), params=[str(treedef), avals], shape=shape, dtype=dtype)}.bin"
    raw = _read(path)
    exported = None
    if raw is not None:
        try:
            exported = jax.export.deserialize(bytearray(raw))
        except Exception:  # noqa: BLE001 - any unreadable entry is traced again
            exported = None
    params = jax.tree_util.tree_unflatten(treedef, [jax.ShapeDtypeStruct(s, t) for s, t in avals])
    image = jax.ShapeDtypeStruct(shape, dtype)
    scalars = (jax.ShapeDtypeStruct((), np.int32), jax.ShapeDtypeStruct((), np.float32))
    backbone = functools.partial(_backbone_fn, cfg=cfg)
    if part == "backbone":
        fn, args = backbone, (params, image, image)
    elif part == "rest":
        fn = lambda p, l, r, i, t, v: _predict_fn(p, l, r, i, t, cfg, v)  # noqa: E731
        if exported is not None:  # the backbone's output shapes as exported: nothing traced again
            args, _ = jax.tree_util.tree_unflatten(
                exported.in_tree, [jax.ShapeDtypeStruct(a.shape, a.dtype) for a in exported.in_avals])
        else:
            args = (params, image, image) + scalars + (jax.eval_shape(backbone, params, image, image),)
    else:
        fn, args = functools.partial(_predict, cfg=cfg), (params, image, image) + scalars
    if exported is None:
        exported = jax.export.export(jax.jit(fn))(*args)
        _write(path, bytes(exported.serialize()))
    # the exported program does not depend on XLA's options; the compiled one (and its
    # compilation-cache key) does
    compiled = jax.jit(exported.call).lower(*args).compile(compiler_options=dict(options) or None)
    _release_free_memory()
    return compiled


def _release_free_memory() -> None:
    """Hand the heap that compiling or loading the executable freed back to the OS
    (glibc's malloc_trim) before the first run allocates its temporaries: the small
    preset's peak at 256x512 drops by about 80 MB. Elsewhere a no-op."""
    import ctypes
    import ctypes.util
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        libc.malloc_trim(0)
    except (OSError, AttributeError):
        pass
