"""The default weights' third recipe: tiny-real continued on larger crops and a wider
disparity range, so that the refinement sees the context and the disparities of
Middlebury-size pairs (quarter-size Middlebury reaches about 70 px over 741 columns).

Starts from the tiny-real weights (train/init/ps_jax_tiny_real.safetensors, the default
weights before this run); the crop grows from 128x256 to 192x384 and the rendered
disparities from 72 to 90 px (about 119 px after the augmentor's scaling, inside the
cost volume's 128). Checkpoints are chosen on held-out synthetic pairs of the same
style and size (val/mean_epe), never on a real pair. Its final step, 520, was the
shipped default until tiny-real-backbone continued it
(train/init/ps_jax_tiny_real_large.safetensors).

    python train/train.py --config tiny-real-large
"""

import dataclasses

from train.configs.tiny_real import CONFIG as REAL

CONFIG = dataclasses.replace(
    REAL,
    name="tiny-real-large",
    init="train/init/ps_jax_tiny_real.safetensors",
    synth_size=(240, 480),
    synth_max_disp=90.0,
    crop=(192, 384),
    lr=1e-4,
    pct_start=0.05,
    total_steps=520,
    val_every=130,
    ckpt_every=65,  # every validated step (130, 260, ...) has a checkpoint to export
)
