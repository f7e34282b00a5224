"""tiny-wide-settle with the "real" scenes mixed back in: every run on "floor" scenes so
far learned floors and lost some accuracy on the plain "real" ones, which the mean with
its start only partly recovered; here each scene is "floor" or "real", evenly (seed 2900,
validated on 16 held-out "floor+real" pairs of 256x512, seed 2901), from tiny-wide-floor's
mean; 200 steps, 21 minutes at 0.20-0.21 steps/s on a 2-core CPU. The mean of its final
weights and its start's was the shipped default until tiny-wide-big continued it (now
train/init/ps_jax_tiny_wide_mix_mean.safetensors),
chosen on held-out synthetic pairs (1.25x, 16 it, EPE px / Bad-2 %, start -> shipped): "floor"
2.50 / 15.35 -> 2.43 / 14.92 (seed 2801) and 1.99 / 12.35 -> 1.96 / 12.09 (seed 2701), level
elsewhere: the 240 "real" pairs 1.03 / 5.22 -> 1.01 / 5.27, "holes" 1.83 / 8.88 -> 1.86 / 8.93.

    python train/train.py --config tiny-wide-mix
    python -m train.average train/init/ps_jax_tiny_wide_floor_mean.safetensors runs/tiny-wide-mix/final.safetensors --out ps_jax/weights/ps_jax_tiny_wide.safetensors
"""

import dataclasses

from train.configs.tiny_wide_settle import CONFIG as SETTLE

CONFIG = dataclasses.replace(
    SETTLE,
    name="tiny-wide-mix",
    synth_style="floor+real",
    seed=2900,  # new scenes and augmentations (held-out pairs: seed + 1)
)
