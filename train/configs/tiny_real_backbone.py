"""The default weights' fourth recipe: tiny-real-large continued with the backbone
trained. The tiny preset has no pretrained Depth Anything V2, so its ViT and mono head
were random and, detached as in the original, never learned: the stereo head read
random patch features, and the structure cue and the Affine-Invariant Fusion read a
random "depth". Here the loss reaches them (``detach_backbone=False``, nothing frozen);
the rest is tiny-real-large's recipe (192x384 crops of 240x480 scenes, up to 90 px).

Starts from the tiny-real-large weights (train/init/ps_jax_tiny_real_large.safetensors);
checkpoints are chosen on the same held-out synthetic pairs (val/mean_epe), never on a
real pair. Its final step, 640 (held-out 1.48 px / 8.6 % against the start's 1.72 / 9.2),
was the shipped default until tiny-real-backbone2 continued it
(train/init/ps_jax_tiny_real_backbone.safetensors).

    python train/train.py --config tiny-real-backbone
"""

import dataclasses

from train.configs.tiny_real_large import CONFIG as LARGE

CONFIG = dataclasses.replace(
    LARGE,
    name="tiny-real-backbone",
    init="train/init/ps_jax_tiny_real_large.safetensors",
    detach_backbone=False,
    freeze=(),
    lr=1e-4,
    pct_start=0.05,
    total_steps=640,
    val_every=160,
    ckpt_every=80,
)
