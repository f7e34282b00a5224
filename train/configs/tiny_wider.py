"""The default weights grown into the tiny-wider preset: the small preset's widths at 1/8
and 1/16 resolution as well (feature-transfer net 32 / 48 channels, stem 32 / 48), the
levels whose features guide the hourglass that filters the group-wise volume into the
geometry encoding volume, where the default's error beside disparity jumps is already
made (docs/jump_bands.py: the initial disparity's Bad-2 by distance from a jump is about
the final one's).

`widen=True` embeds the default weights (train/init/ps_jax_tiny_wide_big_mean.safetensors)
in the wider model without changing their disparity (train/widen.py); then the sixteenth
run's recipe ("floor" or "real" scenes at 384x768 cropped to 320x640, batch 2) at twice its
rate, for the new channels to open. Validated at 1.25x on 16 held-out "floor+real" pairs of
320x640 (seed 3601) and chosen on the held-out sets of `python -m train.heldout`, never on
a real pair. 200 steps, 25 minutes at 0.13-0.16 steps/s on a 2-core CPU. Worse than its
start on five of the seven held-out sets (its own kind 1.20 / 6.02 -> 1.52 / 6.58 EPE px /
Bad-2 %); the mean with its start (`python -m train.widen` writes the start) gains Bad-2
on the "floor" sets only, and is where tiny-wider-settle starts.

    python train/train.py --config tiny-wider
"""

import dataclasses

from train.configs.tiny_wide_big import CONFIG as BIG

CONFIG = dataclasses.replace(
    BIG,
    name="tiny-wider",
    preset="tiny-wider",
    init="train/init/ps_jax_tiny_wide_big_mean.safetensors",  # the shipped default's weights
    widen=True,
    lr=1e-4,
    seed=3600,  # new scenes and augmentations (held-out pairs: seed + 1)
    total_steps=200,
    val_every=200,
)
