"""The dense settle recipe on scenes with weakly textured surfaces besides the floor.

On the held-out sets the error on the plain visible surfaces is a smooth offset, not
noise (the residual after a 21x21 local mean is a quarter of it), and it is largest where
the surfaces are plain: the "floor" pairs' median error there is twice the "real" ones'.
The "plain" style is "floor" with a third of the other surfaces (the background and the
shapes) cut to 10-50 % contrast, so that matching on weak texture is trained on more than
the ground plane. Otherwise tiny-wider-dense-settle5's recipe (5e-5, 200 steps, dense
ground truth, "plain+real" in place of "floor+real"), from its final weights (kept as
train/init/ps_jax_tiny_wider_dense_settle5.safetensors); validated at 1.25x on 16 held-out
"plain+real" pairs of 320x640 (seed + 1) and chosen on the held-out sets of
`python -m train.heldout --dense`, never on a real pair.

    python train/train.py --config tiny-wider-plain
"""

import dataclasses

from train.configs.tiny_wider_dense_settle5 import CONFIG as PREVIOUS

CONFIG = dataclasses.replace(
    PREVIOUS,
    name="tiny-wider-plain",
    init="train/init/ps_jax_tiny_wider_dense_settle5.safetensors",  # pass 5's final weights, the default
    synth_style="plain+real",
    seed=4600,  # new scenes and augmentations (held-out pairs: seed + 1)
)
