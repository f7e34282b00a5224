"""A second pass of tiny-wider-plain's recipe, from the mean of its start and end.

The first pass lowered the held-out all-pixel Bad-2 a little (376 pairs: 9.74 -> 9.70 %,
the mean of its start and end 9.69 %); this checks whether another 200 steps of the same
recipe (5e-5, dense "plain+real" scenes, a new seed) go on. Starts from that mean (kept as
train/init/ps_jax_tiny_wider_plain_mean.safetensors, made by the commands below);
validated at 1.25x on 16 held-out "plain+real" pairs of 320x640 (seed + 1) and chosen on
the held-out sets of `python -m train.heldout --dense`, never on a real pair.

    python train/train.py --config tiny-wider-plain
    python -m train.average train/init/ps_jax_tiny_wider_dense_settle5.safetensors runs/tiny-wider-plain/final.safetensors --out train/init/ps_jax_tiny_wider_plain_mean.safetensors
    python train/train.py --config tiny-wider-plain2
"""

import dataclasses

from train.configs.tiny_wider_plain import CONFIG as PLAIN

CONFIG = dataclasses.replace(
    PLAIN,
    name="tiny-wider-plain2",
    init="train/init/ps_jax_tiny_wider_plain_mean.safetensors",  # the mean of tiny-wider-plain's start and end
    seed=4700,  # new scenes and augmentations (held-out pairs: seed + 1)
)
