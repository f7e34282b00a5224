"""The default weights taught perforated objects: every shape of the earlier scenes is
solid, so a surface inside an object's outline always belongs to it, while real objects
have holes the background shows through (a wheel's rim and spokes, a chair's back, a
shelf, a fence). The "holes" style is "far" with a third of the shapes a ring, a frame or
a lattice of bars 1.5-6 px wide; everything else is tiny-wide-far's recipe.

Starts from the eleventh run's weights (train/init/ps_jax_tiny_wide_far.safetensors);
checkpoints are validated at 1.25x on held-out "holes" pairs of the crop size (seed
2401) and chosen on those and the earlier held-out sets, never on a real pair. Its final
step was the shipped default until tiny-wide-floor continued it (now
train/init/ps_jax_tiny_wide_holes.safetensors; 200 steps, 66 minutes at 0.05 steps/s on a
2-core CPU): on held-out "holes" pairs 1.85 px / 9.0 % against
the start's 2.11 / 9.9 (seed 2501, 24 of 192x384), on its own 16 (256x512) 1.90 / 7.4
against 2.01 / 9.0, on the 240 earlier "real" pairs 1.02 / 5.24 against 1.04 / 5.24.

    python train/train.py --config tiny-wide-holes
"""

import dataclasses

from train.configs.tiny_wide_far import CONFIG as FAR

CONFIG = dataclasses.replace(
    FAR,
    name="tiny-wide-holes",
    init="train/init/ps_jax_tiny_wide_far.safetensors",  # the eleventh run's weights (the default before this run)
    synth_style="holes",
    seed=2400,  # new scenes and augmentations (held-out pairs: seed + 1)
    total_steps=200,
    val_every=100,
)
