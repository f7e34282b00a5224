"""The default weights on dense ground truth: occluded pixels scored in the loss.

Every earlier synthetic run masked the loss to the pixels visible in both views, so the
weights were never told what to predict where the left view's surface is hidden in the
right one (beside every foreground object's left side, and the band at the left edge),
while the original trains on SceneFlow's dense ground truth and real benchmarks score
those pixels too. Same scenes as tiny-wider-settle ("floor+real", 384x768 up to 115 px,
crops 320x640, batch 2) with ``synth_dense=True``, at 1e-4, from the default of that time
(tiny-wider-settle's final weights, kept as train/init/ps_jax_tiny_wider_settle.safetensors); validated at 1.25x on 16 held-out
"floor+real" pairs of 320x640 (seed 3901) scored on all their pixels, and chosen on the
held-out sets of `python -m train.heldout` (with and without --dense), never on a real
pair.

    python train/train.py --config tiny-wider-dense
"""

import dataclasses

from train.configs.tiny_wider_settle import CONFIG as SETTLE

CONFIG = dataclasses.replace(
    SETTLE,
    name="tiny-wider-dense",
    init="train/init/ps_jax_tiny_wider_settle.safetensors",  # tiny-wider-settle's final weights, the default before
    synth_dense=True,
    lr=1e-4,
    seed=3900,  # new scenes and augmentations (held-out pairs: seed + 1)
)
