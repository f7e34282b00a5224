"""The tiny preset from scratch on the built-in synthetic scenes: runs on a CPU with
nothing downloaded (the recipe of the package's default weights).

Nothing is frozen; the ViT and the mono head still keep their random initial values,
because the forward stops their gradients (as the original's no_grad does), so
they act as fixed random feature extractors.
"""

from train.configs.base import TrainConfig

CONFIG = TrainConfig(
    name="tiny-synthetic",
    preset="tiny",
    init=None,
    freeze=(),
    dtype="float32",  # bf16 brings nothing on CPU
    data="synthetic",
    synth_size=(160, 320),
    synth_max_disp=52.0,  # x up to 1.32 by the augmentor's scaling: covers the model's 0..64
    synth_photos="skimage",  # half the surfaces show real photographs
    crop=(128, 256),
    batch=4,
    workers=1,
    lr=4e-4,
    total_steps=1500,
    pct_start=0.05,
    train_iters=12,
    val_every=500,
    val_synthetic=16,
    val_iters=16,
    ckpt_every=100,
    keep=2,
)
