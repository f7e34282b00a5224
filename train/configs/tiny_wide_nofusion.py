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

Not shipped (2026-12-22, 160 steps, about 39 minutes on a Zen 3 2-core CPU): held-out
EPE / Bad-2 at 16 iterations, the mean with its start against the default it started
from: floor+real 320x640 1.28 / 6.28 against 1.20 / 6.02, floor 256x512 2.48 / 15.42
against 2.42 / 14.89, floor 192x384 2.06 / 11.93 against 1.95 / 11.91, holes 1.95 / 9.22
against 1.86 / 8.90, far 1.13 / 4.99 against 1.03 / 4.76, the 240 real 1.03 / 5.40 against
1.01 / 5.30; better only on the 24 real of 256x512 (0.90 / 3.68 against 0.99 / 4.02).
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
