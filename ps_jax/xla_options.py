"""XLA:CPU options ps-jax picks per model and CPU, where a quiet measurement showed a winner.

XLA:CPU (jaxlib 0.10) hands convolutions and dots to YNNPACK by default. Measured
(README, "Speed"): for the tiny preset's narrow convolutions Eigen's are as fast per run
and skip YNNPACK's kernel setup on the first run after compiling or loading (about 0.7 s
of a one-pair process); on an x86 CPU without AVX-512 (Zen 3) Eigen is also faster for
`small` at 32 iterations (0.82-0.89x the default's time: the iterations' convolutions
and 1x1 dots) and for ViT-L's iterations once their wide 3x3 convolutions are Winograd
products (`ps_jax.winograd`: 0.65 s per iteration against 0.80 s on YNNPACK), while
ViT-L's DINOv2 dots are faster on YNNPACK (the fixed part 7.0 s against 8.1 s), so
there DINOv2 compiles as a program of its own with the default (`backbone_options`).
On an AVX-512 CPU (Intel, AMX) YNNPACK was 5-10 % faster for `small`; models wider
than tiny keep XLA's defaults there and wherever the CPU is unknown.
The choice is per compilation (jax's `compiler_options`), so it reaches no other jax
program of the process, and a user whose XLA_FLAGS names the option keeps theirs.
"""
from __future__ import annotations

import functools
import os
import platform
from typing import Optional, Tuple

import jax

YNN_FUSION = "xla_cpu_experimental_ynn_fusion_type"
EIGEN_MAX_FEATURES = 32  # the tiny preset's DPT width: Eigen on every CPU
EIGEN_MAX_FEATURES_AVX2 = 64  # small's: one program; wider (ViT-L) splits off DINOv2


@functools.lru_cache(maxsize=None)
def cpu_has_avx512() -> Optional[bool]:
    """Whether this x86 CPU has AVX-512 (Linux's /proc/cpuinfo flags); None where unknown
    (another OS or architecture), which keeps XLA's defaults for models wider than tiny."""
    if platform.machine().lower() not in ("x86_64", "amd64"):
        return None
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("flags"):
                    return "avx512f" in line.split()
    except OSError:
        pass
    return None


def compiler_options(cfg, backend: Optional[str] = None, avx512: Optional[bool] = None
                     ) -> Tuple[Tuple[str, str], ...]:
    """The options `cfg`'s inference compiles with on `backend` (default: jax's) and a CPU
    with or without AVX-512 (default: this one's), as sorted (name, value) pairs
    (hashable, for caches); () = XLA's defaults."""
    if (backend or jax.default_backend()) != "cpu":
        return ()
    if YNN_FUSION in os.environ.get("XLA_FLAGS", ""):
        return ()  # the user's own setting wins
    off = ((YNN_FUSION, ""),)  # empty list of fusion types: convolutions and dots stay with Eigen
    if cfg.features <= EIGEN_MAX_FEATURES:
        return off
    if (cpu_has_avx512() if avx512 is None else avx512) is False:
        return off  # ViT-L too: its iterations' Winograd products (`ps_jax.winograd`) are Eigen's
    return ()


def backbone_options(cfg, backend: Optional[str] = None, avx512: Optional[bool] = None
                     ) -> Optional[Tuple[Tuple[str, str], ...]]:
    """The options DINOv2 compiles with as a program of its own (`model.encode_vit`),
    or None where it stays in the one inference program. ViT-L on an x86 CPU without
    AVX-512: its large dots are faster on YNNPACK (XLA's default), the rest on Eigen."""
    if cfg.features <= EIGEN_MAX_FEATURES_AVX2 or compiler_options(cfg, backend, avx512) == ():
        return None
    return ()
