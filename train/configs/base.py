"""The training configuration: one frozen dataclass; configs are instances of it."""

from __future__ import annotations

import dataclasses

from train.step import ORIGINAL_FREEZE


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Every knob of ``train/train.py``; override any field on the command line (``--help`` lists them)."""

    name: str = "custom"  # the run's name ({name} in the folders below)
    # model
    preset: str = "vitl"  # a ps_jax.config preset: tiny, small, vitl (or an ablation row)
    init: str | None = None  # DAv2 .pth (the original's start), a PromptStereo checkpoint, or None (random)
    widen: bool = False  # init holds a narrower model (smaller feat_dim / stem_dim): grow it into preset (train/widen.py)
    init_variant: bool = False  # init holds another variant of preset's widths (e.g. fusion 'aif' for 'none'): shared tensors carried over (train/variant.py)
    freeze: tuple[str, ...] = ORIGINAL_FREEZE  # path prefixes held fixed (no gradient, no optimizer state)
    detach_backbone: bool = True  # False: the loss reaches DINOv2 and the mono head (the original detaches them)
    dtype: str = "bfloat16"  # compute dtype (params stay float32)
    remat: bool = False  # jax.checkpoint of each refinement iteration
    max_disp: int | None = None  # the cost volume's range (None: the preset's); the weights do not depend on it
    # data
    data: str = "sceneflow"  # a mix of train/data/readers.py, or 'synthetic'
    roots: dict[str, str] = dataclasses.field(default_factory=dict)  # dataset name -> root folder
    synth_size: tuple[int, int] = (256, 512)  # rendered size of the synthetic scenes, before augmenting
    synth_max_disp: float = 64.0  # largest rendered disparity (px, before the augmentor's scaling)
    synth_photos: str | None = None  # 'skimage': some surfaces show scikit-image's sample photographs
    synth_photo_prob: float = 0.5  # share of the surfaces that show a photograph
    synth_length: int = 1_000_000  # scenes per pass over the synthetic set
    synth_style: str = "basic"  # scene style(s) of train/data/synthetic.py: 'basic', 'real', 'far', 'holes',
    # 'floor', 'plain', or names joined by '+' ('floor+real': each scene one of them, evenly)
    synth_dense: bool = False  # ground truth on occluded pixels too (as SceneFlow's), not the visible ones only
    crop: tuple[int, int] = (384, 768)  # training crop (H W) after the augmentor
    aug_scale: tuple[float, float] = (-0.2, 0.4)  # log2 range of the augmentor's random scaling (the original's)
    batch: int = 8  # global batch over all devices and hosts
    workers: int = 4  # loader processes per host
    # optimisation (the original: AdamW 2e-4, wd 0.01, OneCycle pct 0.01, clip 1.0)
    lr: float = 2e-4  # OneCycle's peak learning rate
    total_steps: int = 200_000  # the schedule's length
    stop_step: int | None = None  # end this sitting after this step (saved, not exported); the schedule runs on
    pct_start: float = 0.01  # share of the schedule spent warming up
    weight_decay: float = 0.01  # AdamW's decoupled weight decay
    clip: float = 1.0  # gradient-norm clip (torch's clip_grad_norm_)
    train_iters: int = 16  # refinement iterations in the training forward
    stop_disp_grad: bool = True  # detach the disparity at each iteration (the original); False: through all
    mono_loss: float = 0.0  # weight of a scale/shift-invariant loss on the mono head's depth (0: the original); needs detach_backbone False
    edge_loss: float = 0.0  # extra loss weight of the pixels within edge_radius px of a disparity jump (0: the original's loss)
    edge_radius: int = 8  # px of the training crop
    mono_bias: float | None = None  # set the mono head's last bias to this before step 0: a dead final ReLU (depth 0 everywhere) has no gradient
    seed: int = 666  # initial weights, data order and augmentation
    max_nonfinite_steps: int = 5  # non-finite steps are skipped; this many in a row stop the run (exit 3)
    # parallelism
    distributed: bool = False  # call jax.distributed.initialize()
    num_devices: int | None = None  # None = all
    fsdp_min_size: int | None = None  # shard leaves with at least this many elements over 'data'
    # validation
    val_every: int = 10_000  # steps between validations
    val_sets: tuple[tuple[str, str], ...] = ()  # (eval dataset name, root) pairs of ps_jax.datasets; absent ones skipped
    val_synthetic: int = 0  # held-out synthetic pairs (at the crop size) to validate on
    val_iters: int = 32  # refinement iterations when validating
    val_input_scale: float = 1.0  # validate on the pairs resized by this (ps_jax.input_scale), as the weights will run
    best_metric: str | None = "val/mean_epe"  # the validation figure that keeps the best checkpoint (lower is better)
    # checkpoints and logs
    ckpt_dir: str = "runs/{name}/checkpoints"  # orbax checkpoints, resumed from when present
    ckpt_every: int = 10_000  # steps between checkpoints
    keep: int = 3  # newest checkpoints kept (the best one is kept besides)
    log_dir: str = "runs/{name}"  # metrics.jsonl and TensorBoard events
    tensorboard: bool = True  # write TensorBoard event files
    export: str | None = "runs/{name}/final.safetensors"  # final weights, original torch layout
    allow_config_change: bool = False  # resume though a field that changes the run differs from the checkpoint's
