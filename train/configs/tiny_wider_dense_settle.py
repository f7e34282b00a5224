"""tiny-wider-dense's mean with its start, settled on dense ground truth at half the rate.

At 1e-4 the dense run (200 steps) lowered the held-out error on all pixels on every set
(EPE -0.25 to -0.37 px) but raised it on the visible ones (the rate alone did that to
tiny-wider as well); the mean of its weights and its start's keeps most of the first and
less of the second, and tiny-wider-settle's recipe (5e-5 from such a mean) is what then
gained on both. Dense "floor+real" scenes as tiny-wider-dense, 5e-5, 200 steps, from that
mean (kept as train/init/ps_jax_tiny_wider_dense_mean.safetensors); validated at 1.25x on
16 held-out dense "floor+real" pairs of 320x640 (seed 4001) and chosen on the held-out
sets of `python -m train.heldout` (with and without --dense), never on a real pair.

    python train/train.py --config tiny-wider-dense
    python -m train.average train/init/ps_jax_tiny_wider_settle.safetensors runs/tiny-wider-dense/final.safetensors --out train/init/ps_jax_tiny_wider_dense_mean.safetensors
    python train/train.py --config tiny-wider-dense-settle
"""

import dataclasses

from train.configs.tiny_wider_dense import CONFIG as DENSE

CONFIG = dataclasses.replace(
    DENSE,
    name="tiny-wider-dense-settle",
    init="train/init/ps_jax_tiny_wider_dense_mean.safetensors",  # tiny-wider-dense's mean with the default before it
    lr=5e-5,
    seed=4000,  # new scenes and augmentations (held-out pairs: seed + 1)
)
