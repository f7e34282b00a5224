"""The tiny-wide preset grown from the default weights: twice the tiny preset's widths at
1/4 and 1/2 resolution (16-channel matching descriptors, 4 per correlation group, and a
wider image stem), the parts that carry full-resolution texture into the cost volume.

On real pairs the tiny default's error is mostly imprecision on textured surfaces (its
median error on the held-out synthetic pairs is 0.30 px, on a real pair it is several
times that) rather than failures in occlusions or textureless areas, and its 8-channel
descriptors (2 per group) are the narrowest part of the matching path.

`widen=True` embeds the default weights (train/init/ps_jax_tiny_real_backbone2.safetensors)
in the wider model without changing their disparity (train/widen.py), so the run starts
where the default is; then tiny-real-backbone2's recipe (192x384 crops, up to 90 px,
nothing frozen, the backbone trained). Checkpoints are chosen on held-out synthetic pairs
(val/mean_epe, seed 901), never on a real pair. Its final step, 640 (1.10 px / 7.1 %
there against the start's 1.14 / 7.5; 92 minutes at 0.12 steps/s on a 2-core CPU), was the
shipped default until tiny-wide-large continued it (train/init/ps_jax_tiny_wide.safetensors).

    python train/train.py --config tiny-wide
"""

import dataclasses

from train.configs.tiny_real_backbone2 import CONFIG as BACKBONE2

CONFIG = dataclasses.replace(
    BACKBONE2,
    name="tiny-wide",
    preset="tiny-wide",
    init="train/init/ps_jax_tiny_real_backbone2.safetensors",
    widen=True,
    seed=900,  # new scenes and augmentations (held-out pairs: seed + 1)
    total_steps=640,
    val_every=160,
    ckpt_every=80,
)
