"""The default weights taught ground planes: the scenes so far stood on no floor, while
real ones mostly do (a floor, a road, a table top), plain and often shaded, its disparity
rising from the far wall to the bottom row with objects standing on it. The "floor" style
is "holes" with half the scenes on such a plane; everything else is tiny-wide-holes'
recipe.

Starts from the twelfth run's weights (train/init/ps_jax_tiny_wide_holes.safetensors);
checkpoints are validated at 1.25x on held-out "floor" pairs of the crop size (seed
2601) and chosen on those and the earlier held-out sets, never on a real pair. 300 steps,
63 minutes at 0.08-0.09 steps/s on a 2-core CPU. Its final step alone is much better on
floors (held-out "floor" pairs, seed 2701, 24 of 192x384: 1.81 px / 11.2 % against the
start's 2.48 / 15.7) but forgets elsewhere (24 "real" of 256x512: 1.02 / 4.0 -> 1.31 /
5.3); the mean of its weights and its start's keeps most of both and was the shipped
default until tiny-wide-mix (now train/init/ps_jax_tiny_wide_floor_mean.safetensors): "floor"
1.99 / 12.4, its own 16 1.46 / 9.9 (start 1.92 / 12.4), the 240 earlier "real" pairs 1.03 /
5.22 (start 1.02 / 5.24).

    python train/train.py --config tiny-wide-floor
    python -m train.average train/init/ps_jax_tiny_wide_holes.safetensors runs/tiny-wide-floor/final.safetensors --out train/init/ps_jax_tiny_wide_floor_mean.safetensors
"""

import dataclasses

from train.configs.tiny_wide_holes import CONFIG as HOLES

CONFIG = dataclasses.replace(
    HOLES,
    name="tiny-wide-floor",
    init="train/init/ps_jax_tiny_wide_holes.safetensors",  # the twelfth run's weights (the default before this run)
    synth_style="floor",
    seed=2600,  # new scenes and augmentations (held-out pairs: seed + 1)
    total_steps=300,
)
