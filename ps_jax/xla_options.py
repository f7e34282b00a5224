"""XLA:CPU options ps-jax picks per model, where a quiet measurement showed a winner.

One so far. XLA:CPU (jaxlib 0.10) hands convolutions to YNNPACK by default; for the
tiny preset's narrow convolutions Eigen's are as fast per run and skip YNNPACK's kernel
setup on the first run after compiling or loading (about 0.7 s of a one-pair process),
while for `small` and ViT-L YNNPACK is 5-10 % faster per run (README, "XLA CPU
options"). So models whose DPT head is no wider than the tiny preset's (tiny, tiny-wide)
compile without the YNNPACK fusion.
The choice is per compilation (jax's `compiler_options`), so it reaches no other jax
program of the process, and a user whose XLA_FLAGS names the option keeps theirs.
"""
from __future__ import annotations

import os
from typing import Optional, Tuple

import jax

YNN_FUSION = "xla_cpu_experimental_ynn_fusion_type"
EIGEN_MAX_FEATURES = 32  # the tiny preset's DPT width; small is 64, ViT-L 256


def compiler_options(cfg, backend: Optional[str] = None) -> Tuple[Tuple[str, str], ...]:
    """The options `cfg`'s inference compiles with on `backend` (default: jax's), as
    sorted (name, value) pairs (hashable, for caches); () = XLA's defaults."""
    if (backend or jax.default_backend()) != "cpu":
        return ()
    if YNN_FUSION in os.environ.get("XLA_FLAGS", ""):
        return ()  # the user's own setting wins
    if cfg.features > EIGEN_MAX_FEATURES:
        return ()
    return ((YNN_FUSION, ""),)  # empty list of fusion types: convolutions stay with Eigen
