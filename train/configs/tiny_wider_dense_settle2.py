"""A second pass of tiny-wider-dense-settle from its final weights, with a new seed.

The first pass (5e-5, 200 steps on dense "floor+real" scenes) lowered the held-out error
on all pixels on every set; this checks whether another 200 steps of the same recipe go
on doing so (tiny-wider-settle's second pass did not, on visible pixels). Starts from the
first pass's final weights (kept as train/init/ps_jax_tiny_wider_dense_settle.safetensors);
validated at 1.25x on 16 held-out dense "floor+real" pairs of 320x640 (seed 4101) and
chosen on the held-out sets of `python -m train.heldout` (with and without --dense), never
on a real pair.

    python train/train.py --config tiny-wider-dense-settle2
"""

import dataclasses

from train.configs.tiny_wider_dense_settle import CONFIG as SETTLE

CONFIG = dataclasses.replace(
    SETTLE,
    name="tiny-wider-dense-settle2",
    init="train/init/ps_jax_tiny_wider_dense_settle.safetensors",  # the first pass's final weights
    seed=4100,  # new scenes and augmentations (held-out pairs: seed + 1)
)
