"""The default weights' fifth recipe: tiny-real-backbone run through a second OneCycle
of the same length. Its held-out error was still falling at the end of the first
(1.62 -> 1.50 -> 1.48 px at steps 320, 480, 640) and its training crops' error was
several pixels, so the net is underfit, not at a floor. Same data, crops and
iterations; nothing frozen, the backbone trained.

Starts from the tiny-real-backbone weights (train/init/ps_jax_tiny_real_backbone.safetensors);
checkpoints are chosen on its held-out synthetic pairs (val/mean_epe, seed 701), never on
a real pair. Its weights (train/init/ps_jax_tiny_real_backbone2.safetensors, the default until tiny-wide)
are this run's final step, 640: 1.45 px / 9.1 % there against the start's 1.51 / 9.2, and
1.40 / 8.5 against 1.48 / 8.6 on tiny-real-backbone's held-out pairs.

    python train/train.py --config tiny-real-backbone2
"""

import dataclasses

from train.configs.tiny_real_backbone import CONFIG as BACKBONE

CONFIG = dataclasses.replace(
    BACKBONE,
    name="tiny-real-backbone2",
    init="train/init/ps_jax_tiny_real_backbone.safetensors",
    seed=700,  # new scenes and augmentations (and held-out pairs, seed + 1), not a replay of the first cycle's
)
