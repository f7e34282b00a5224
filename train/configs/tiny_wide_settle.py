"""tiny-wide-floor's mean settled: the mean of that run's final weights and its start's (the
default before tiny-wide-mix) is a point no run trained at; this run continues from it on the
same "floor" scenes (half on a ground plane, a third of the shapes perforated, half the
backgrounds distant) at half the rate, so the mean's balance between the scene kinds is
kept while the training fits it.

Starts from tiny-wide-floor's mean (train/init/ps_jax_tiny_wide_floor_mean.safetensors,
the default before tiny-wide-mix); validated at 1.25x on 16 held-out "floor" pairs of
256x512 (seed 2801). 200 steps, 18 minutes at 0.21 steps/s on a 2-core CPU. Not shipped:
it learns floors again and loses on the rest (held-out, 1.25x, 16 it, EPE px / Bad-2 %:
"floor" seed 2701 1.99 / 12.35 -> 1.88 / 10.99, the 240 "real" pairs 1.03 / 5.22 -> 1.08 /
5.68; its mean with the start 1.92 / 11.59 and 1.05 / 5.44). The same with the gradient
through every iteration (`--stop_disp_grad=False --name=tiny-wide-through`, which also
trains the fusion confidence) ends alike (1.90 / 11.52, 1.05 / 5.52).

    python train/train.py --config tiny-wide-settle
"""

import dataclasses

from train.configs.tiny_wide_floor import CONFIG as FLOOR

CONFIG = dataclasses.replace(
    FLOOR,
    name="tiny-wide-settle",
    init="train/init/ps_jax_tiny_wide_floor_mean.safetensors",  # tiny-wide-floor's mean, the default before tiny-wide-mix
    lr=5e-5,  # half tiny-wide-floor's: the start is already balanced, meant to forget less
    seed=2800,  # new scenes and augmentations (held-out pairs: seed + 1)
    total_steps=200,
)
