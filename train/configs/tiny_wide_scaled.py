"""The default weights trained for the resolution they run at: the package runs them on
the pair enlarged 1.25x (`ps_jax.api.DEFAULT_WEIGHTS_INPUT_SCALE`, chosen on held-out
synthetic pairs), so this recipe shifts the augmentor's random scaling by the same
factor (log2 range -0.2..0.4 -> 0.12..0.72, 1.09x..1.65x), widens the cost volume to the
160 px the package uses, and validates on held-out synthetic pairs enlarged 1.25x.
Everything else is tiny-wide's recipe (192x384 crops of 240x480 scenes up to 90 px).

Starts from the tiny-wide weights (train/init/ps_jax_tiny_wide.safetensors); checkpoints
are chosen on held-out synthetic pairs (seed 1001 and the earlier runs' sets, at 1.25x),
never on a real pair.

    python train/train.py --config tiny-wide-scaled
"""

import dataclasses

from train.configs.tiny_wide import CONFIG as WIDE

CONFIG = dataclasses.replace(
    WIDE,
    name="tiny-wide-scaled",
    init="train/init/ps_jax_tiny_wide.safetensors",  # the tiny-wide weights (the default before the tenth run)
    widen=False,
    max_disp=160,
    aug_scale=(0.12, 0.72),
    val_input_scale=1.25,
    seed=1000,  # new scenes and augmentations (held-out pairs: seed + 1)
    total_steps=400,
    val_every=200,
    ckpt_every=80,
)
