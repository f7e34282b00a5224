"""The default weights' second recipe: the tiny preset continued from the first default
weights (tiny-synthetic) on scenes closer to real photographs, over the range real
Middlebury-size pairs need.

The "real" scene style adds curved surfaces, thin bars, defocus blur and per-view gamma,
colour balance and noise; disparities reach 72 px before the augmentor's scaling (up to
about 95 px after it), inside the cost volume's 128. Checkpoints are chosen on the
held-out synthetic pairs (val/mean_epe), never on a real pair.

Its weights (train/init/ps_jax_tiny_real.safetensors, the default weights until
tiny-real-large continued them) are this run stopped after step 1,752 of the
4,000-step schedule and continued on a 3,000-step one:

    python train/train.py --config tiny-real --stop_step=1752
    python train/train.py --config tiny-real --total_steps=3000 --allow_config_change True
"""

import dataclasses

from train.configs.tiny_synthetic import CONFIG as FIRST

# what differs from the first recipe; everything else (crop, batch, iterations, ...) is kept
CONFIG = dataclasses.replace(
    FIRST,
    name="tiny-real",
    init="train/init/ps_jax_tiny_synthetic.safetensors",
    max_disp=128,
    synth_max_disp=72.0,
    synth_photo_prob=0.6,
    synth_style="real",
    lr=2e-4,
    total_steps=4000,
    val_every=250,
    ckpt_every=50,
)
