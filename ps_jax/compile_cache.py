"""JAX's persistent compilation cache, on by default for `load_model` and the CLI.

A second process that runs a shape already compiled loads the executable from
disk instead of compiling it again. The cache lives in the user cache folder
(`$XDG_CACHE_HOME/ps-jax/xla`, else `~/.cache/ps-jax/xla`).

- Off switch: `PS_JAX_COMPILATION_CACHE=0` in the environment,
  `load_model(..., compilation_cache=False)` or `ps-jax ... --no-compilation-cache`.
- JAX's cache is process-wide, so the first call in a process decides; a later
  `compilation_cache=False` does not turn off a cache an earlier call turned on.
- A user's own setting wins: if `jax_compilation_cache_dir` is already set (by
  `jax.config.update` or `JAX_COMPILATION_CACHE_DIR`), nothing here touches jax's
  configuration, whatever the switch says.
- Sharing: jax writes an entry with a plain `write_bytes`, so without a lock a
  process could read another's half-written entry. Unless the user set a size
  limit, the cache gets one (`MAX_BYTES`, least recently used entries evicted),
  which makes jax take a file lock (`filelock`) around every read and write: two
  processes sharing the folder never see a partial entry. A read that fails anyway
  is a warning and a normal compile in jax, never a wrong executable.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Mapping, Optional

import jax

ENV = "PS_JAX_COMPILATION_CACHE"
MAX_BYTES = 4 << 30  # LRU bound (and file locking) when the user sets none
_OFF = ("0", "false", "no", "off")
_ON = ("", "1", "true", "yes", "on")


def default_cache_dir(environ: Mapping[str, str] = os.environ) -> Path:
    """`$XDG_CACHE_HOME/ps-jax/xla`, else `~/.cache/ps-jax/xla`."""
    base = environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "ps-jax" / "xla"


def enabled_by_env(environ: Mapping[str, str] = os.environ) -> bool:
    """The `PS_JAX_COMPILATION_CACHE` switch (unset: on)."""
    value = environ.get(ENV, "1").strip().lower()
    if value in _OFF:
        return False
    if value in _ON:
        return True
    raise ValueError(f"{ENV} must be 0 or 1, got {value!r}")


def active_cache_dir() -> Optional[Path]:
    """The folder jax's persistent cache uses now, or None."""
    d = jax.config.jax_compilation_cache_dir
    return Path(d) if d else None


def enable_compilation_cache(enabled: Optional[bool] = None, path=None) -> Optional[Path]:
    """Turn on jax's persistent compilation cache in `path` (default:
    `default_cache_dir()`) unless `enabled` is False (None: the environment switch).

    Returns the folder in use afterwards (the user's own when they set one), or None.
    """
    if active_cache_dir() is not None:
        return active_cache_dir()  # the user's (or an earlier call's) setting stands
    if enabled is None:
        enabled = enabled_by_env()
    if not enabled:
        return None
    d = Path(path) if path is not None else default_cache_dir()
    try:
        d.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None  # an unwritable cache folder only costs compile time
    if jax.config.jax_compilation_cache_max_size == -1 and _have_filelock():
        jax.config.update("jax_compilation_cache_max_size", MAX_BYTES)
    jax.config.update("jax_compilation_cache_dir", str(d))
    return d


def _have_filelock() -> bool:
    try:
        import filelock  # noqa: F401
    except ImportError:
        return False
    return True
