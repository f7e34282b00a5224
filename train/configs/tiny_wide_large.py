"""The default weights on larger crops: the package runs them on the pair enlarged 1.25x
(a quarter-size Middlebury pair is then about 625x926 px), while tiny-wide was trained
on 192x384 crops. The last time the crops grew (tiny-real -> tiny-real-large, 128x256 ->
192x384) the real pair's error fell the most of any run since; here scenes are rendered
at 320x640 with disparities up to 115 px (up to 152 px after the augmentor's scaling,
inside the 160 px cost volume the package runs at) and cropped to 256x512. Batch 2 keeps
a step's pixels about tiny-wide's (2x256x512 against 4x192x384); a step still took 14-22 s
on a 2-core CPU against tiny-wide's 8.

Starts from the tiny-wide weights (the default before this run, kept as
train/init/ps_jax_tiny_wide.safetensors); checkpoints are validated at the package's input
scale, 1.25x, on held-out synthetic pairs of this size (seed 1201) and chosen on those and
the earlier runs' held-out sets, never on a real pair. Its weights, this run
stopped after step 160 of the 480-step schedule and finished on a 320-step one (about 105
minutes at 0.04-0.07 steps/s on a 2-core CPU, partly beside other jobs; on its held-out pairs
0.63 px / 2.2 % against the start's 0.74 / 2.6), were the shipped default until
tiny-wide-far continued them (train/init/ps_jax_tiny_wide_large.safetensors).

    python train/train.py --config tiny-wide-large --stop_step=160
    python train/train.py --config tiny-wide-large --total_steps=320 --allow_config_change True
"""

import dataclasses

from train.configs.tiny_wide import CONFIG as WIDE

CONFIG = dataclasses.replace(
    WIDE,
    name="tiny-wide-large",
    init="train/init/ps_jax_tiny_wide.safetensors",  # the tiny-wide weights (the default before the tenth run)
    widen=False,
    synth_size=(320, 640),
    synth_max_disp=115.0,
    crop=(256, 512),
    batch=2,
    max_disp=160,
    val_input_scale=1.25,
    seed=1200,  # new scenes and augmentations (held-out pairs: seed + 1)
    total_steps=480,
    val_every=160,
    ckpt_every=80,
)
