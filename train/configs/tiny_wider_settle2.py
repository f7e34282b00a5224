"""A second pass of tiny-wider-settle's recipe from its weights (the default after the
twenty-first run), with a new seed, so new scenes, augmentations and held-out pairs: the
twenty-first gained on most held-out sets at 5e-5, and the sixth run's second OneCycle of
the same recipe gained again. Validated at 1.25x on 16 held-out "floor+real" pairs of
320x640 (seed 3801) and chosen on the held-out sets of `python -m train.heldout`, never on
a real pair. 200 steps, 24 minutes at 0.15 steps/s on a 2-core CPU. Not shipped: the run
and its mean with the start lose on the largest held-out pairs (320x640: 1.20 / 5.67 ->
1.47 / 6.52 and 1.31 / 6.14 EPE px / Bad-2 %), the mean gains a little on the others.

    python train/train.py --config tiny-wider-settle2
"""

import dataclasses

from train.configs.tiny_wider_settle import CONFIG as SETTLE

CONFIG = dataclasses.replace(
    SETTLE,
    name="tiny-wider-settle2",
    init="train/init/ps_jax_tiny_wider_settle.safetensors",  # tiny-wider-settle's final weights
    seed=3800,  # new scenes and augmentations (held-out pairs: seed + 1)
)
