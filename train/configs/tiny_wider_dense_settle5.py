"""Pass 5 of the dense settle recipe, from tiny-wider-dense-settle4's final weights.

The same 5e-5, 200 steps on dense "floor+real" scenes as the passes before it, with new
scenes (its own seed); starts from pass 4's final weights (kept as
train/init/ps_jax_tiny_wider_dense_settle4.safetensors); validated at 1.25x on 16
held-out dense "floor+real" pairs of 320x640 (seed + 1) and chosen on the held-out sets
of `python -m train.heldout` (with and without --dense), never on a real pair. Its final
weights are the shipped default (ps_jax/weights/ps_jax_tiny_wider.safetensors): held-out,
all pixels (--dense), 1.25x, 16 it, the 376 pairs pooled, passes 2 -> 3 -> 4 -> 5:
1.89 px / 9.98 % -> 1.87 / 9.91 -> 1.87 / 9.76 -> 1.84 / 9.74; 200 steps, 33 minutes on
a 2-core CPU (partly beside held-out scoring).

    python train/train.py --config tiny-wider-dense-settle5
    cp runs/tiny-wider-dense-settle5/final.safetensors ps_jax/weights/ps_jax_tiny_wider.safetensors
"""

import dataclasses

from train.configs.tiny_wider_dense_settle4 import CONFIG as PREVIOUS

CONFIG = dataclasses.replace(
    PREVIOUS,
    name="tiny-wider-dense-settle5",
    init="train/init/ps_jax_tiny_wider_dense_settle4.safetensors",  # pass 4's final weights
    seed=4500,  # new scenes and augmentations (held-out pairs: seed + 1)
)
