"""A third pass of the dense settle recipe, from tiny-wider-dense-settle2's final weights.

Each of the two earlier 5e-5 passes on dense "floor+real" scenes lowered the held-out
error on all pixels (pooled Bad-2 10.39 -> 10.08 -> 9.98 %); this checks whether a third
does. Starts from the second pass's final weights (the default of that time, kept as
train/init/ps_jax_tiny_wider_dense_settle2.safetensors); validated at 1.25x on 16
held-out dense "floor+real" pairs of 320x640 (seed 4201) and chosen on the held-out sets
of `python -m train.heldout` (with and without --dense), never on a real pair.

    python train/train.py --config tiny-wider-dense-settle3
    cp runs/tiny-wider-dense-settle3/final.safetensors train/init/ps_jax_tiny_wider_dense_settle3.safetensors
"""

import dataclasses

from train.configs.tiny_wider_dense_settle2 import CONFIG as SETTLE2

CONFIG = dataclasses.replace(
    SETTLE2,
    name="tiny-wider-dense-settle3",
    init="train/init/ps_jax_tiny_wider_dense_settle2.safetensors",  # the second pass's final weights
    seed=4200,  # new scenes and augmentations (held-out pairs: seed + 1)
)
