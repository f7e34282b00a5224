"""XLA:CPU options ps-jax picks per model and CPU, where a quiet measurement showed a winner.

XLA:CPU (jaxlib 0.10) hands convolutions and dots to YNNPACK by default. Measured
(README, "Speed"): for the tiny preset's narrow convolutions Eigen's are as fast per run
and skip YNNPACK's kernel setup on the first run after compiling or loading (about 0.7 s
of a one-pair process); on an x86 CPU without AVX-512 (Zen 3) Eigen is also faster for
`small` at 32 iterations (0.82-0.89x the default's time: the iterations' convolutions
and 1x1 dots), while on an AVX-512 CPU (Intel, AMX) YNNPACK was 5-10 % faster for it;
for ViT-L on Zen 3 neither wins at every size (0.85-0.91x at 256x512, 1.08x at
384x768: its ViT's dots are faster on YNNPACK). So tiny-width models, and models up to
small's width on an x86 CPU without AVX-512, compile without the YNNPACK fusion; the
rest keep XLA's defaults.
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
EIGEN_MAX_FEATURES_AVX2 = 64  # small's: Eigen on x86 without AVX-512 (ViT-L is 256)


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
    if cfg.features <= EIGEN_MAX_FEATURES_AVX2 and (cpu_has_avx512() if avx512 is None else avx512) is False:
        return off
    return ()
