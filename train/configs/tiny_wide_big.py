"""The default weights on the largest crops yet: at the package's 1.25x input scale a
quarter-size Middlebury pair is about 625x926 px, and the weights were trained on
256x512 crops (the tenth run's growth from 192x384 was better on every held-out set of
its size). Scenes "floor" or "real", evenly, as tiny-wide-mix, rendered at 384x768 with
disparities up to 115 px as before (up to 152 px after the augmentor's scaling, inside
the 160 px cost volume), cropped to 320x640, batch 2, at tiny-wide-mix's rate.

Starts from tiny-wide-mix's mean (the default before this run, kept as
train/init/ps_jax_tiny_wide_mix_mean.safetensors); validated at 1.25x on 16 held-out
"floor+real" pairs of the crop size (seed 3001) and chosen on those and the earlier
held-out sets (`python -m train.heldout`), never on a real pair. 160 steps, 44 minutes at
0.04-0.07 steps/s on a 2-core CPU. The mean of its final weights and its start's is the
shipped default (ps_jax/weights/ps_jax_tiny_wide.safetensors): held-out, 1.25x, 16 it,
EPE px / Bad-2 %, start -> shipped: its own 16 of 320x640 1.25 / 6.26 -> 1.20 / 6.02, the
24 "real" of 256x512 1.05 / 4.21 -> 0.99 / 4.02, level or better on the rest (the 240 "real"
pairs 1.01 / 5.27 -> 1.01 / 5.30, "holes" 1.86 / 8.93 -> 1.86 / 8.90).

    python train/train.py --config tiny-wide-big
    python -m train.average train/init/ps_jax_tiny_wide_mix_mean.safetensors runs/tiny-wide-big/final.safetensors --out ps_jax/weights/ps_jax_tiny_wide.safetensors
"""

import dataclasses

from train.configs.tiny_wide_mix import CONFIG as MIX

CONFIG = dataclasses.replace(
    MIX,
    name="tiny-wide-big",
    init="train/init/ps_jax_tiny_wide_mix_mean.safetensors",  # tiny-wide-mix's mean, the default before this run
    synth_size=(384, 768),
    crop=(320, 640),
    seed=3000,  # new scenes and augmentations (held-out pairs: seed + 1)
    total_steps=160,
    val_every=80,
    ckpt_every=20,
)
