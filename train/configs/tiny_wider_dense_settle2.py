"""A second pass of tiny-wider-dense-settle from its final weights, with a new seed.

The first pass (5e-5, 200 steps on dense "floor+real" scenes) lowered the held-out error
on all pixels on every set; this checks whether another 200 steps of the same recipe go
on doing so (tiny-wider-settle's second pass did not, on visible pixels). Starts from the
first pass's final weights (kept as train/init/ps_jax_tiny_wider_dense_settle.safetensors);
validated at 1.25x on 16 held-out dense "floor+real" pairs of 320x640 (seed 4101) and
chosen on the held-out sets of `python -m train.heldout` (with and without --dense), never
on a real pair. Its final weights were the shipped default until pass 5 (kept as
train/init/ps_jax_tiny_wider_dense_settle2.safetensors): held-out, all pixels (--dense),
1.25x, 16 it, the 376 pairs pooled, tiny-wider-settle -> these: 2.32 px / 10.72 % ->
1.89 / 9.98 (visible pixels 1.19 / 6.03 -> 1.21 / 6.18); 200 steps, 27 minutes on a 2-core
CPU.

    python train/train.py --config tiny-wider-dense-settle2
    cp runs/tiny-wider-dense-settle2/final.safetensors train/init/ps_jax_tiny_wider_dense_settle2.safetensors
"""

import dataclasses

from train.configs.tiny_wider_dense_settle import CONFIG as SETTLE

CONFIG = dataclasses.replace(
    SETTLE,
    name="tiny-wider-dense-settle2",
    init="train/init/ps_jax_tiny_wider_dense_settle.safetensors",  # the first pass's final weights
    seed=4100,  # new scenes and augmentations (held-out pairs: seed + 1)
)
