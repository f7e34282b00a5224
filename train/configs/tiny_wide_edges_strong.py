"""tiny-wide-edges with the band beside the jumps weighed harder and a larger step:
the pixels within 16 px of a ground-truth jump weigh 1 + 4 (tiny-wide-edges: 1 + 2), lr
3e-4 (1e-4), seed 3500 (held-out pairs: 3501), otherwise tiny-wide-edges' recipe from
the same start. tiny-wide-edges moved the weights by 1.3 % (relative L2) and left the
band's error where it was (held-out "floor+real" pairs of 320x640, visible pixels 2-5 /
5-10 / 10-20 px from a jump: Bad-2 32.1 / 17.3 / 8.3 % before, 31.8 / 17.2 / 8.3 after).

    python train/train.py --config tiny-wide-edges-strong
"""

import dataclasses

from train.configs.tiny_wide_edges import CONFIG as EDGES

CONFIG = dataclasses.replace(
    EDGES,
    name="tiny-wide-edges-strong",
    edge_loss=4.0,
    lr=3e-4,
    seed=3500,  # new scenes and augmentations (held-out pairs: seed + 1)
)
