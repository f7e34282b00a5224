"""Memory needed by one inference call, estimated from the config before compiling.

The estimate is a fit to XLA's own buffer assignment (``compiled.memory_analysis()``
of ``api._predict``: temporaries + arguments + outputs) of the tiny preset at
64x128 .. 384x768; see :func:`estimate_bytes` for the formula. It exists to refuse
sizes that cannot fit (a 4000x6000 pair) with a message instead of an XLA
``RESOURCE_EXHAUSTED`` traceback, not to predict the peak to the byte.
"""
from __future__ import annotations

import os

from .config import PromptStereoConfig, attention_chunk

__all__ = ["estimate_bytes", "available_bytes", "check_memory", "MemoryLimitError", "format_bytes"]

# Fitted constants (bytes), tiny preset, float32, see estimate_bytes().
FIXED = 0.6e6
PER_PIXEL_PER_CHANNEL = 1.73  # per padded pixel and per DPT feature channel
PER_PIXEL_PER_VOLUME_CELL = 6.58  # per padded pixel and per max_disp * gwc_group / 16
PER_TOKEN_PAIR_PER_HEAD = 3.27  # per (ViT token)^2 and attention head of one view in a chunk


class MemoryLimitError(ValueError):
    """The estimated memory of a call is above the limit."""


def estimate_bytes(cfg: PromptStereoConfig, batch: int, height: int, width: int, param_bytes: int = 0) -> int:
    """Bytes one ``predict`` call of ``batch`` pairs of padded ``height x width`` needs.

    ``P = batch * height * width`` padded pixels, ``T = height * width / 256`` ViT tokens
    (the ViT sees a 7/8 resize in 14 px patches):

        bytes = param_bytes + 28 * P                                   (inputs, output)
              + 0.6e6 + P * (1.73 * features + 6.58 * max_disp * gwc_group / 16)
              + 3.27 * g * T^2                                         (attention)

    with g the view-heads the ViT's attention core holds at once (`config.attention_chunk`
    of the 2 * batch * num_heads view-heads; it runs them a chunk at a time).

    Least-squares fit of XLA's temporaries for the tiny preset (features 32, max_disp
    64 / 192, gwc_group 4, 2 heads; 7 cases from 64x128 to 384x768, batch 1 and 2):
    within 7 % of each. Against the benchmark's figures of the small and ViT-L presets
    at 256x512 and 384x768 it is 3 % under to 16 % over. bfloat16 is estimated as
    float32 (an upper bound).
    """
    p = int(batch) * int(height) * int(width)
    tokens = int(height) * int(width) / 256.0
    per_pixel = PER_PIXEL_PER_CHANNEL * cfg.features + PER_PIXEL_PER_VOLUME_CELL * cfg.max_disp * cfg.gwc_group / 16
    attention = PER_TOKEN_PAIR_PER_HEAD * attention_chunk(2 * int(batch) * cfg.vit.num_heads) * tokens ** 2
    return int(param_bytes + 28 * p + FIXED + p * per_pixel + attention)


def available_bytes() -> tuple[int, str]:
    """``(bytes, where)``: the accelerator's memory limit (``bytes_limit``) if JAX reports
    one, else the host's available memory (``MemAvailable``)."""
    try:
        import jax

        stats = jax.devices()[0].memory_stats() or {}
        if stats.get("bytes_limit"):
            return int(stats["bytes_limit"]), f"memory of {jax.devices()[0].device_kind}"
    except Exception:  # noqa: BLE001 - any backend without memory_stats falls through to the host figure
        pass
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024, "available host memory"
    except OSError:
        pass
    return int(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")), "available host memory"


def format_bytes(n: float) -> str:
    return f"{n / 2 ** 30:.2f} GiB" if n >= 2 ** 30 else f"{n / 2 ** 20:.1f} MiB"


def check_memory(cfg: PromptStereoConfig, batch: int, height: int, width: int, padded: tuple[int, int],
                 param_bytes: int = 0, limit: int | None = None, scale: float = 1.0) -> int:
    """Raise :class:`MemoryLimitError` when the estimate for ``padded`` (the network's
    padded size; the input is ``height x width``, resized by ``scale`` before the
    network) exceeds ``limit`` (None: :func:`available_bytes`); return the estimate."""
    need = estimate_bytes(cfg, batch, padded[0], padded[1], param_bytes)
    if limit is None:
        limit, where = available_bytes()
        if where == "available host memory":
            # the weights are already resident on the host: in the estimate, not in MemAvailable
            limit += int(param_bytes)
            where = "available host memory plus the loaded weights"
    else:
        where = "the given limit"
    if need > limit:
        raise MemoryLimitError(
            f"a {'batch of ' + str(batch) + ' ' if batch > 1 else ''}{width}x{height} pair "
            f"({f'at {scale:g}x, ' if scale != 1 else ''}padded {padded[1]}x{padded[0]}) needs about {format_bytes(need)} by the memory estimate, over "
            f"{format_bytes(limit)} ({where}); pass a larger max_memory (--max-memory) to try anyway")
    return need
