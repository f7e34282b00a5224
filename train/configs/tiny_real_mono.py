"""The default weights' seventh recipe: tiny-real-backbone2 with its mono head revived
and taught relative depth.

The tiny preset has no pretrained Depth Anything V2, and its random init leaves the mono
head's final ReLU dead: its depth is 0 on every pixel (pre-activation -0.10 to -0.06 on
synthetic crops), so through six runs the structure cue's normalised mono depth and the
Affine-Invariant Fusion read a constant and no gradient ever reached the head. Here its
last bias is set to 1 (``mono_bias``: the pre-activation becomes 1.00-1.05, all live) and
the mono loss (``mono_loss=1``: its gradient on the head is about the stereo loss's there)
supervises the depth with the ground truth's ordering, scale and shift free.

Starts from tiny-real-backbone2's weights (train/init/ps_jax_tiny_real_backbone2.safetensors,
the previous default); same data, crops, iterations and schedule; seed 800 (held-out pairs
seed 801). Checkpoints are chosen on those held-out synthetic pairs (val/mean_epe), never
on a real pair.

Outcome (not shipped): held-out 1.69 px / 8.2 % at step 640 against the start's
1.66 / 7.6 (best EPE 1.63 at step 320, Bad-2 11.1 %), and 2.17 / 10.8 against 1.45 / 9.1
on tiny-real-backbone2's held-out pairs; the head's relative-depth loss there ends at
1.23, worse than a constant's 1.0. These scenes give depth no monocular cue to learn.

    python train/train.py --config tiny-real-mono
"""

import dataclasses

from train.configs.tiny_real_backbone2 import CONFIG as BACKBONE2

CONFIG = dataclasses.replace(
    BACKBONE2,
    name="tiny-real-mono",
    init="train/init/ps_jax_tiny_real_backbone2.safetensors",
    mono_bias=1.0,
    mono_loss=1.0,
    seed=800,  # new scenes, augmentations and held-out pairs (seed + 1)
)
