"""Pass 4 of the dense settle recipe, from tiny-wider-dense-settle3's final weights.

The same 5e-5, 200 steps on dense "floor+real" scenes as the passes before it, with new
scenes (its own seed); starts from pass 3's final weights (kept as
train/init/ps_jax_tiny_wider_dense_settle3.safetensors); validated at 1.25x on 16
held-out dense "floor+real" pairs of 320x640 (seed + 1) and chosen on the held-out sets
of `python -m train.heldout` (with and without --dense), never on a real pair.

    python train/train.py --config tiny-wider-dense-settle4
    cp runs/tiny-wider-dense-settle4/final.safetensors train/init/ps_jax_tiny_wider_dense_settle4.safetensors
"""

import dataclasses

from train.configs.tiny_wider_dense_settle3 import CONFIG as PREVIOUS

CONFIG = dataclasses.replace(
    PREVIOUS,
    name="tiny-wider-dense-settle4",
    init="train/init/ps_jax_tiny_wider_dense_settle3.safetensors",  # pass 3's final weights
    seed=4400,  # new scenes and augmentations (held-out pairs: seed + 1)
)
