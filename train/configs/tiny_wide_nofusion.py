"""The default weights without the Affine-Invariant Fusion. The tiny weights' mono head
has no pretraining and gives no depth (its final ReLU is dead: 0 everywhere), so the
fusion blends the geometry volume's initial disparity about half and half with that
disparity's own median, and the iterations start far behind it (Bad-2 on 12 held-out
"real" pairs: initial 12.1 %, the fused start 38.7 %, after 16 iterations 10.0 %). This
run drops the fusion's confidence head (preset tiny-wide-nofusion, fusion "none") and
trains the iterations to start from the initial disparity itself; otherwise
tiny-wide-big's data and rate.

Starts from tiny-wide-big's mean (the default before this run, kept as
train/init/ps_jax_tiny_wide_big_mean.safetensors), its tensors carried over but the
confidence head's (--init_variant); chosen on the held-out synthetic sets
(`python -m train.heldout`), never on a real pair.

    python train/train.py --config tiny-wide-nofusion
"""

import dataclasses

from train.configs.tiny_wide_big import CONFIG as BIG

CONFIG = dataclasses.replace(
    BIG,
    name="tiny-wide-nofusion",
    preset="tiny-wide-nofusion",
    init="train/init/ps_jax_tiny_wide_big_mean.safetensors",  # tiny-wide-big's mean, the default before this run
    init_variant=True,  # an "aif" checkpoint into the "none" variant: the confidence head is dropped
    seed=3300,  # new scenes and augmentations (held-out pairs: seed + 1)
)
