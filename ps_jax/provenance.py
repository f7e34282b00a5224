"""What produced a result: package and library versions, the device, the checkpoint's hash, the config.

Recorded in ``summary.json`` so that a table can be traced back to what made it.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
from pathlib import Path

__all__ = ["file_sha256", "checkpoint_sha256", "versions", "device", "config_dict", "record"]


def file_sha256(path: str | os.PathLike, chunk: int = 1 << 20) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


def checkpoint_sha256(path: str | os.PathLike | None) -> str | None:
    """sha256 of a checkpoint file; of a folder, the sha256 of its sorted
    ``relative/path\\0<file sha256>\\n`` lines (so renaming or changing any file changes it)."""
    if path is None:
        return None
    p = Path(path)
    if p.is_file():
        return file_sha256(p)
    if not p.is_dir():
        return None
    h = hashlib.sha256()
    for f in sorted(x for x in p.rglob("*") if x.is_file()):
        h.update(f"{f.relative_to(p).as_posix()}\0{file_sha256(f)}\n".encode())
    return h.hexdigest()


def versions() -> dict:
    """Versions of ps_jax, jax and jaxlib (None where not importable)."""
    out = {}
    for name in ("ps_jax", "jax", "jaxlib"):
        try:
            mod = __import__(name)
            out[name] = getattr(mod, "__version__", None)
        except ImportError:
            out[name] = None
    return out


def device() -> str | None:
    """The first JAX device, as ``platform: kind`` (e.g. ``gpu: NVIDIA H100``)."""
    try:
        import jax

        d = jax.devices()[0]
        return f"{d.platform}: {getattr(d, 'device_kind', d)}"
    except Exception:  # no backend: record that there was none rather than fail the run
        return None


def config_dict(cfg) -> dict | None:
    """A model config as plain JSON values (frozen dataclasses, nested)."""
    if cfg is None:
        return None
    if dataclasses.is_dataclass(cfg):
        d = dataclasses.asdict(cfg)
    elif hasattr(cfg, "__dict__"):
        d = dict(vars(cfg))
    else:
        return None
    return _jsonable(d)


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if x is None or isinstance(x, (bool, int, str)):
        return x
    if isinstance(x, float):
        return x if x == x and abs(x) != float("inf") else str(x)
    return str(x)


def record(model, checkpoint: str | os.PathLike | None) -> dict:
    """``{"versions", "device", "checkpoint", "checkpoint_sha256", "config"}`` for a summary."""
    return {
        "versions": versions(),
        "device": device(),
        "checkpoint": None if checkpoint is None else str(checkpoint),
        "checkpoint_sha256": checkpoint_sha256(checkpoint),
        "config": config_dict(getattr(model, "config", None)),
    }
