"""The training configuration: one frozen dataclass; configs are instances of it."""

from __future__ import annotations

import dataclasses

from train.step import ORIGINAL_FREEZE


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Every knob of ``train/train.py``; override any field on the command line (``--help`` lists them)."""

    name: str = "custom"
    # model
    preset: str = "vitl"
    init: str | None = None  # DAv2 .pth (the original's start), a PromptStereo checkpoint, or None (random)
    freeze: tuple[str, ...] = ORIGINAL_FREEZE  # path prefixes held fixed (no gradient, no optimizer state)
    dtype: str = "bfloat16"  # compute dtype (params stay float32)
    remat: bool = False  # jax.checkpoint of each refinement iteration
    max_disp: int | None = None  # the cost volume's range (None: the preset's); the weights do not depend on it
    # data
    data: str = "sceneflow"  # a mix of train/data/readers.py, or 'synthetic'
    roots: dict[str, str] = dataclasses.field(default_factory=dict)  # dataset name -> root folder
    synth_size: tuple[int, int] = (256, 512)  # rendered size of the synthetic scenes, before augmenting
    synth_max_disp: float = 64.0
    synth_photos: str | None = None  # 'skimage': some surfaces show scikit-image's sample photographs
    synth_photo_prob: float = 0.5
    synth_length: int = 1_000_000
    synth_style: str = "basic"  # a scene style of train/data/synthetic.py: 'basic' or 'real'
    crop: tuple[int, int] = (384, 768)
    batch: int = 8  # global batch over all devices and hosts
    workers: int = 4  # loader processes per host
    # optimisation (the original: AdamW 2e-4, wd 0.01, OneCycle pct 0.01, clip 1.0)
    lr: float = 2e-4
    total_steps: int = 200_000
    # end this sitting after this step (saved, not exported); the schedule still runs to total_steps
    stop_step: int | None = None
    pct_start: float = 0.01
    weight_decay: float = 0.01
    clip: float = 1.0
    train_iters: int = 16
    stop_disp_grad: bool = True
    seed: int = 666
    # a step with a non-finite loss, gradient norm or update is skipped; this many in a row stop the run
    max_nonfinite_steps: int = 5
    # parallelism
    distributed: bool = False  # call jax.distributed.initialize()
    num_devices: int | None = None  # None = all
    fsdp_min_size: int | None = None  # shard leaves with at least this many elements over 'data'
    # validation: (eval dataset name, root) pairs of ps_jax.datasets, skipped where absent
    val_every: int = 10_000
    val_sets: tuple[tuple[str, str], ...] = ()
    val_synthetic: int = 0  # held-out synthetic pairs (at the crop size) to validate on
    val_iters: int = 32
    best_metric: str | None = "val/mean_epe"
    # checkpoints and logs
    ckpt_dir: str = "runs/{name}/checkpoints"
    ckpt_every: int = 10_000
    keep: int = 3
    log_dir: str = "runs/{name}"
    tensorboard: bool = True
    export: str | None = "runs/{name}/final.safetensors"  # final weights, original torch layout
    # resume even though a field that changes the run differs from the checkpoint's
    allow_config_change: bool = False
