"""tiny-wider's mean with its start, on the sixteenth run's recipe at that run's rate.

At 1e-4 the widened run lost on most held-out sets and its mean with the start gained
only on the "floor" ones; the sixteenth run's rate (5e-5), which kept its mean level or
better everywhere, checks whether the rate rather than the width did that. Starts from
the mean of tiny-wider's final weights and its widened start (made by the commands
below); validated at 1.25x on 16 held-out "floor+real" pairs of 320x640 (seed 3701) and
chosen on the held-out sets of `python -m train.heldout`, never on a real pair. 200
steps, 24 minutes at 0.15 steps/s on a 2-core CPU. Its final weights were the shipped
default until tiny-wider-dense-settle2 (kept as train/init/ps_jax_tiny_wider_settle.safetensors): held-out, 1.25x, 16 it, EPE px /
Bad-2 %, the default before -> these: its own kind at 320x640 1.20 / 6.02 -> 1.20 / 5.67,
"floor" 256x512 2.42 / 14.89 -> 2.47 / 13.79, the 240 "real" 1.01 / 5.30 -> 1.00 / 5.09,
all 376 pairs 1.19 / 6.26 -> 1.19 / 6.03. Its start is kept as
train/init/ps_jax_tiny_wider_mean.safetensors, which the commands below make:

    python train/train.py --config tiny-wider
    python -m train.widen train/init/ps_jax_tiny_wide_big_mean.safetensors --preset tiny-wider --seed 3600 --out runs/tiny-wider_start.safetensors
    python -m train.average runs/tiny-wider_start.safetensors runs/tiny-wider/final.safetensors --out train/init/ps_jax_tiny_wider_mean.safetensors
    python train/train.py --config tiny-wider-settle
    cp runs/tiny-wider-settle/final.safetensors train/init/ps_jax_tiny_wider_settle.safetensors
"""

import dataclasses

from train.configs.tiny_wider import CONFIG as WIDER

CONFIG = dataclasses.replace(
    WIDER,
    name="tiny-wider-settle",
    init="train/init/ps_jax_tiny_wider_mean.safetensors",  # tiny-wider's mean with its start
    widen=False,
    lr=5e-5,
    seed=3700,  # new scenes and augmentations (held-out pairs: seed + 1)
)
