"""The default weights' recipe sized for one GPU's few minutes instead of a CPU's hours.

Every pass since tiny-wider-dense-settle5 ran 200 steps of batch 2 (400 scenes, 2 h on a
2-core AVX2 CPU); the held-out all-pixel Bad-2 has stopped falling at that size (9.48 %
after tiny-wider-plain2, 9.60 % after a third pass, 9.49 % for the mean of the two). One
GPU with a dozen loader cores should see far more scenes in minutes (an estimate, not yet
measured: 0.68 s to draw one 384x768 scene on one core here): batch 8, the rate 1e-4, and
the schedule's length from `python -m train.timed`, which measures the step rate and fits
a whole OneCycle into the budget (`total_steps` below is only its placeholder). Otherwise
tiny-wider-plain2's data ("plain+real", dense ground truth, rendered 384x768 up to 115 px,
crops 320x640, 12 iterations), from its final weights (the shipped default, kept as
train/init/ps_jax_tiny_wider_plain2.safetensors); validated at 1.25x on 16 held-out
"plain+real" pairs of 320x640 (seed + 1) and chosen on the held-out sets of
`python -m train.heldout --dense`, never on a real pair.

    bash train/accelerator.sh OUT 420
"""

import dataclasses

from train.configs.tiny_wider_plain3 import CONFIG as PREVIOUS

CONFIG = dataclasses.replace(
    PREVIOUS,
    name="tiny-wider-gpu",
    init="train/init/ps_jax_tiny_wider_plain2.safetensors",  # the shipped default
    batch=8,
    workers=12,  # of 16 cores: the scenes are drawn on the CPU
    lr=1e-4,
    total_steps=1000,  # train.timed plans the real length
    ckpt_every=250,
    val_every=1_000_000,  # at the end only: the planned tail holds one validation
    seed=4900,  # new scenes and augmentations (held-out pairs: seed + 1)
    tensorboard=False,  # metrics.jsonl carries the same figures
)
