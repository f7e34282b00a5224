"""A third pass of tiny-wider-plain's recipe, from tiny-wider-plain2's final weights.

The second pass lowered the held-out all-pixel Bad-2 over the 376 pairs from 9.69 % (its
start) to 9.48 %, more than any pass before it; this checks whether a third (5e-5, 200
steps, dense "plain+real" scenes, a new seed) goes on. Starts from pass 2's final weights
(kept as train/init/ps_jax_tiny_wider_plain2.safetensors); validated at 1.25x on 16
held-out "plain+real" pairs of 320x640 (seed + 1) and chosen on the held-out sets of
`python -m train.heldout --dense`, never on a real pair.

    python train/train.py --config tiny-wider-plain3
"""

import dataclasses

from train.configs.tiny_wider_plain2 import CONFIG as PREVIOUS

CONFIG = dataclasses.replace(
    PREVIOUS,
    name="tiny-wider-plain3",
    init="train/init/ps_jax_tiny_wider_plain2.safetensors",  # pass 2's final weights
    seed=4800,  # new scenes and augmentations (held-out pairs: seed + 1)
)
