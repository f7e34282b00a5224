"""Model configurations: frozen dataclasses with the official presets.

The values mirror the original code's hydra config (`config/model/promptstereo.yaml`)
and the DINOv2 encoder presets.
"""
from __future__ import annotations

import dataclasses
from typing import Tuple

RECURRENT_UNITS = ("pru", "convgru")
# Fields that change the weights' meaning: a checkpoint of one value refuses another.
VARIANT_FIELDS = ("recurrent_unit", "structure_prompt", "motion_prompt", "fusion", "pru_init",
                  "prompt_block", "features", "out_channels", "feat_dim", "stem_dim", "gwc_group",
                  "corr_levels", "corr_radius")


@dataclasses.dataclass(frozen=True)
class ViTConfig:
    """DINOv2 encoder (patch 14, pos-embed grid 37x37, LayerScale, no registers)."""

    embed_dim: int = 1024
    depth: int = 24
    num_heads: int = 16
    mlp_ratio: float = 4.0
    patch_size: int = 14
    img_size: int = 518
    layers: Tuple[int, ...] = (4, 11, 17, 23)  # 0-based blocks returned to the DPT head
    ln_eps: float = 1e-6

    @property
    def grid(self) -> int:
        return self.img_size // self.patch_size


VIT_PRESETS = {
    "vits": ViTConfig(384, 12, 6, layers=(2, 5, 8, 11)),
    "vitb": ViTConfig(768, 12, 12, layers=(2, 5, 8, 11)),
    "vitl": ViTConfig(1024, 24, 16, layers=(4, 11, 17, 23)),
    "vitg": ViTConfig(1536, 40, 24, layers=(9, 19, 29, 39)),
}


@dataclasses.dataclass(frozen=True)
class PromptStereoConfig:
    """Whole-model configuration. `max_disp` is the original's `gwc_max_disp`."""

    vit: ViTConfig = VIT_PRESETS["vitl"]
    features: int = 256
    out_channels: Tuple[int, int, int, int] = (256, 512, 1024, 1024)
    feat_dim: Tuple[int, int, int, int] = (64, 128, 192, 256)
    stem_dim: Tuple[int, int, int, int, int] = (32, 64, 128, 192, 256)
    max_disp: int = 192
    gwc_group: int = 8
    corr_levels: int = 2
    corr_radius: int = 4
    n_downsample: int = 2
    # Architecture variants (the paper's ablations); the defaults are the released model.
    recurrent_unit: str = "pru"  # pru | convgru (the RAFT-Stereo / IGEV multi-level ConvGRU)
    structure_prompt: bool = True  # structure cue (mono feature + |norm mono - norm stereo|)
    motion_prompt: bool = True  # the PRU's motion-cue residual (the gate always sees motion)
    fusion: str = "aif"  # aif (Affine-Invariant Fusion) | none (init_disp enters unfused)
    pru_init: str = "dav2"  # dav2 (PRU level i from DAv2 refinenet{i+1}) | random
    prompt_block: str = "separate"  # separate | merged | zero_init residual prompt blocks
    # Runtime options (not part of the weights).
    dtype: str = "float32"  # compute dtype of convs/matmuls: float32 | bfloat16 | float64
    lookup: str = "gather"  # volume sampling: gather (fast on CPU/GPU) | tent (matmul, TPU)
    remat: bool = False  # jax.checkpoint the iteration body (training memory)
    # The original runs DINOv2 and the mono head under no_grad; False lets the loss reach
    # them (the package's tiny default weights, whose backbone has no pretraining).
    detach_backbone: bool = True
    # Unroll the iteration scan: XLA:CPU runs the weight-gradient convolutions inside a
    # while loop on a slow path (0.93 s vs 18 ms measured), so CPU training unrolls
    # (the training step sets it through resolve_unroll).
    unroll: bool = False

    def __post_init__(self):
        problems = []
        if self.feat_dim[3] != self.features:
            problems.append(f"feat_dim[3]={self.feat_dim[3]} must equal features={self.features}")
        if self.feat_dim[0] % self.gwc_group:
            problems.append(f"feat_dim[0]={self.feat_dim[0]} must be a multiple of gwc_group={self.gwc_group}")
        if self.max_disp % 32 or self.max_disp <= 0:
            problems.append(f"max_disp={self.max_disp} must be a positive multiple of 32")
        if self.n_downsample != 2:
            problems.append("n_downsample must be 2 (features live at 1/4 resolution)")
        if self.dtype not in ("float32", "bfloat16", "float64"):
            problems.append(f"dtype={self.dtype!r} must be 'float32', 'bfloat16' or 'float64' "
                            "(float64 needs jax_enable_x64; for gradient checks)")
        if self.lookup not in ("gather", "tent"):
            problems.append(f"lookup={self.lookup!r} must be 'gather' or 'tent'")
        for field, allowed in (("recurrent_unit", RECURRENT_UNITS), ("fusion", ("aif", "none")),
                               ("pru_init", ("dav2", "random")),
                               ("prompt_block", ("separate", "merged", "zero_init"))):
            if getattr(self, field) not in allowed:
                problems.append(f"{field}={getattr(self, field)!r} must be one of {', '.join(allowed)}")
        if self.recurrent_unit == "convgru":
            if not self.motion_prompt:
                problems.append("recurrent_unit='convgru' needs motion_prompt=True (the motion "
                                "features are the GRU's input)")
            if self.prompt_block != "separate" or self.pru_init != "dav2":
                problems.append("prompt_block and pru_init describe the PRU; leave them at their "
                                "defaults with recurrent_unit='convgru'")
        if problems:
            raise ValueError("invalid PromptStereoConfig: " + "; ".join(problems))

    @property
    def num_disp(self) -> int:
        """Disparity slots of the group-wise volume at 1/4 resolution."""
        return self.max_disp // 4

    @property
    def corr_channels(self) -> int:
        """Channels of one lookup of the combined volume (owned by cost_volume.py)."""
        from .cost_volume import CostVolume
        return CostVolume.channels(self.gwc_group, self.corr_radius, self.corr_levels)

    def variant(self) -> dict:
        """The architecture fields that decide which tensors exist and what they mean."""
        return {k: getattr(self, k) for k in VARIANT_FIELDS}

    @property
    def mask_channels(self) -> int:
        # The original writes (2 ** n_downsample ** 2) * 9: ** is right-associative.
        return (2 ** (self.n_downsample ** 2)) * 9

    def replace(self, **kw) -> "PromptStereoConfig":
        return dataclasses.replace(self, **kw)


PRESETS = {
    "vitl": PromptStereoConfig(),
    "vitl-576": PromptStereoConfig(max_disp=576),
    "small": PromptStereoConfig(
        vit=VIT_PRESETS["vits"],
        features=64,
        out_channels=(48, 96, 192, 384),
        feat_dim=(16, 32, 48, 64),
        stem_dim=(8, 16, 32, 48, 64),
    ),
    "tiny": PromptStereoConfig(
        vit=ViTConfig(32, 12, 2, layers=(2, 5, 8, 11)),
        features=32,
        out_channels=(16, 32, 64, 128),
        feat_dim=(8, 16, 24, 32),
        stem_dim=(4, 8, 16, 24, 32),
        max_disp=64,
        gwc_group=4,
    ),
}
# tiny with twice the 1/4- and 1/2-resolution widths (the small preset's feat_dim[0] and
# stem_dim[:2]): 16-channel matching descriptors (4 per correlation group) and a wider
# image stem, the parts that carry full-resolution texture into the cost volume
PRESETS["tiny-wide"] = PRESETS["tiny"].replace(feat_dim=(16, 16, 24, 32), stem_dim=(8, 16, 16, 24, 32))
# tiny-wide with the small preset's widths at 1/8 and 1/16 too (feature-transfer net and
# stem), the levels whose features guide the hourglass that makes the geometry volume
PRESETS["tiny-wider"] = PRESETS["tiny-wide"].replace(feat_dim=(16, 32, 48, 32), stem_dim=(8, 16, 32, 48, 32))
# tiny-wide without the Affine-Invariant Fusion: the tiny weights' mono head (no pretraining)
# gives no depth, so the fusion can only pull the initial disparity towards its median
PRESETS["tiny-wide-nofusion"] = PRESETS["tiny-wide"].replace(fusion="none")


# The rows of the paper's ablation tables as variants of a base config. Module
# effectiveness: the ConvGRU baseline, then PRU, the prompts and AIF added one by one.
# PRU design: initialisation and the form of the prompt blocks.
ABLATIONS = {
    "convgru": dict(recurrent_unit="convgru", structure_prompt=False, fusion="none"),
    "pru-noprompt": dict(structure_prompt=False, motion_prompt=False, fusion="none"),
    "pru-motion": dict(structure_prompt=False, fusion="none"),
    "pru-prompts": dict(fusion="none"),
    "full": dict(),
    "pru-random-init": dict(pru_init="random"),
    "prompt-merged": dict(prompt_block="merged"),
    "prompt-zero-init": dict(prompt_block="zero_init"),
}
for _base in ("tiny", "small", "vitl"):
    for _row, _fields in ABLATIONS.items():
        if _row != "full":
            PRESETS[f"{_base}-{_row}"] = PRESETS[_base].replace(**_fields)


def get_config(preset) -> PromptStereoConfig:
    """A preset name or a config object -> config."""
    if isinstance(preset, PromptStereoConfig):
        return preset
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; known: {', '.join(PRESETS)}")
    return PRESETS[preset]


def resolve_unroll(requested: bool | None, backend: str | None = None) -> bool:
    """Whether the refinement scan is unrolled (``PromptStereoConfig.unroll``): as
    ``requested``, or for None on the CPU backend only (XLA:CPU's slow
    weight-gradient convolutions inside a loop). ``backend`` defaults to jax's."""
    if requested is not None:
        return bool(requested)
    if backend is None:
        import jax

        backend = jax.default_backend()
    return backend == "cpu"


# In config, not vit.py, because the memory estimate of every predict needs it without importing Flax.
HEADS_PER_CHUNK = 4  # measured on a 2-core CPU: 4 heads' logits (4 MB at 513 tokens) stay in cache


def attention_chunk(n_heads: int) -> int:
    """Heads per chunk of the attention core: the largest divisor of n_heads <= HEADS_PER_CHUNK."""
    return max(g for g in range(1, HEADS_PER_CHUNK + 1) if n_heads % g == 0)
