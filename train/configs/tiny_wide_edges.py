"""The default weights with the pixels near disparity jumps weighted up in the loss.

Where the default loses to StereoSGBM on the Motorcycle pair is not the plain surfaces
far from a jump (0.3 % Bad-2 beyond 40 px of one) but a band beside every jump: visible
pixels 2-5 px from one are 26 % Bad-2, 5-10 px 17 %, 10-20 px 9 %, the foreground's
disparity spread over the background beside it (and the background's over thin
foreground parts). The held-out synthetic pairs show the same band (mix-320: 27, 17, 8
%), and so does the geometry volume's initial disparity before any iteration (40, 26,
19, 10 % on the real pair from the edge out), so it is learned, not a gap between the
synthetic and the real scenes. Under the original's L1 every pixel pulls with the same
gradient whatever its error, and the band is a minority of the pixels: here the pixels
within 16 px of a ground-truth jump above 1 px weigh 1 + 2 in both the initial and the
sequence terms (``edge_loss``, ``edge_radius``; 0 = the original's loss).

Otherwise tiny-wide-big's recipe ("floor+real" scenes rendered at 384x768 up to 115 px,
crops 320x640, batch 2) at tiny-wide-far's rate 1e-4, from the default weights (the
tiny-wide-big mean, kept as train/init/ps_jax_tiny_wide_big_mean.safetensors), seed
3400 (held-out pairs: 3401), 160 steps; chosen on the held-out synthetic sets
(`python -m train.heldout`), never on a real pair.

    python train/train.py --config tiny-wide-edges
"""

import dataclasses

from train.configs.tiny_wide_big import CONFIG as BIG

CONFIG = dataclasses.replace(
    BIG,
    name="tiny-wide-edges",
    init="train/init/ps_jax_tiny_wide_big_mean.safetensors",  # tiny-wide-big's mean, the default before this run
    edge_loss=2.0,
    edge_radius=16,
    lr=1e-4,
    seed=3400,  # new scenes and augmentations (held-out pairs: seed + 1)
    val_every=160,
)
