"""The default weights taught distant backgrounds: the "real" scenes put the background
15-30 % into the disparity range, so a crop rarely shows disparities under ~15 px, while
real scenes reach down to zero (a far wall, the sky). On held-out scenes whose background
is distant (seed 2101, 24 pairs of 192x384 up to 90 px), the tenth run's weights
overestimate disparities under 5 px by a median 1.5 px (35 % Bad-2 there; 3.9 px / 14.7 %
over those pairs against about 1.1 px / 6 % on the "real" ones). The "far" style draws
half the backgrounds from the range's far end; everything else is tiny-wide-large's recipe.

Starts from the tenth run's weights (train/init/ps_jax_tiny_wide_large.safetensors);
checkpoints are validated at 1.25x on held-out "far" pairs of the crop size (seed 2201)
and chosen on those and the earlier held-out "real" sets, never on a real pair. Its final
step was the shipped default until tiny-wide-holes continued it (now
train/init/ps_jax_tiny_wide_far.safetensors; 240 steps, about
90 minutes at 0.04-0.05 steps/s on a 2-core CPU): on the distant-background pairs 1.96 px /
7.4 % against the start's 3.93 / 14.7 (under 5 px: a median +0.76 px, 14.7 % Bad-2), on the
240 earlier "real" pairs 1.04 / 5.24 against 1.02 / 5.46.

    python train/train.py --config tiny-wide-far
"""

import dataclasses

from train.configs.tiny_wide_large import CONFIG as LARGE

CONFIG = dataclasses.replace(
    LARGE,
    name="tiny-wide-far",
    init="train/init/ps_jax_tiny_wide_large.safetensors",  # the tenth run's weights (the default before this run)
    synth_style="far",
    seed=2200,  # new scenes and augmentations (held-out pairs: seed + 1)
    total_steps=240,
    val_every=80,
    ckpt_every=40,
)
