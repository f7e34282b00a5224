"""The default weights' second recipe: the tiny preset continued from the first default
weights (tiny-synthetic) on scenes closer to real photographs, over the range real
Middlebury-size pairs need.

The "real" scene style adds curved surfaces, thin bars, defocus blur and per-view gamma,
colour balance and noise; disparities reach 72 px before the augmentor's scaling (up to
about 95 px after it), inside the cost volume's 128. Checkpoints are chosen on the
held-out synthetic pairs (val/mean_epe), never on a real pair.
"""

from train.configs.base import TrainConfig

CONFIG = TrainConfig(
    name="tiny-real",
    preset="tiny",
    init="ps_jax/weights/ps_jax_tiny_synthetic.safetensors",
    freeze=(),
    dtype="float32",
    max_disp=128,
    data="synthetic",
    synth_size=(160, 320),
    synth_max_disp=72.0,
    synth_photos="skimage",
    synth_photo_prob=0.6,
    synth_style="real",
    crop=(128, 256),
    batch=4,
    workers=1,
    lr=2e-4,
    total_steps=4000,
    pct_start=0.05,
    train_iters=12,
    val_every=250,
    val_synthetic=16,
    val_iters=16,
    ckpt_every=50,
    keep=2,
)
