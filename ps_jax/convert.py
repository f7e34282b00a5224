"""Checkpoint files: official PromptStereo (.safetensors / .pth), Depth Anything V2
(.pth), converted orbax directories; config inference from tensor shapes; the
original training's initialisation from a DAv2 checkpoint; export back to torch."""
from __future__ import annotations

import dataclasses
import functools
import json
import re
from pathlib import Path
from typing import Dict, Mapping, Optional, Tuple

import jax
import numpy as np

from . import checkpoint as ck
from .config import PRESETS, VARIANT_FIELDS, VIT_PRESETS, PromptStereoConfig, ViTConfig, get_config
from .model import init_params

_HEADS = {v.embed_dim: v.num_heads for v in VIT_PRESETS.values()}
_LAYERS = {v.depth: v.layers for v in VIT_PRESETS.values()}


def read_state_dict(path) -> Dict[str, np.ndarray]:
    """A torch checkpoint file -> {key: float32 numpy array}.

    .safetensors is read without torch; .pth/.pt need torch (the `torch` extra).
    A wrapper dict ({"state_dict": ...} / {"model": ...}) and a DDP `module.`
    prefix are unwrapped.
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"checkpoint not found: {path}")
    if path.suffix == ".safetensors":
        from safetensors.numpy import load_file
        state = load_file(str(path))
    elif path.suffix in (".pth", ".pt", ".bin", ".ckpt"):
        try:
            import torch
        except ImportError as e:  # pragma: no cover - depends on the environment
            raise ImportError(f"reading {path.name} needs torch: pip install 'ps-jax[torch]'") from e
        obj = torch.load(str(path), map_location="cpu", weights_only=True)
        for k in ("state_dict", "model", "module"):
            if isinstance(obj, dict) and k in obj and isinstance(obj[k], dict):
                obj = obj[k]
        state = {k: v.detach().float().numpy() for k, v in obj.items() if hasattr(v, "detach")}
    else:
        raise ValueError(f"unknown checkpoint format {path.suffix!r} ({path}): "
                         "expected .safetensors, .pth or a converted directory")
    if state and all(k.startswith("module.") for k in state):
        state = {k[len("module."):]: v for k, v in state.items()}
    return {k: np.asarray(v, np.float32) for k, v in state.items()}


def is_dav2(state: Mapping) -> bool:
    """A bare Depth Anything V2 state dict (pretrained.* / depth_head.*)."""
    return any(k.startswith("depth_head.") for k in state) and not any(k.startswith("fnet.") for k in state)


def infer_variant(state: Mapping[str, np.ndarray]) -> Dict[str, object]:
    """The architecture fields that the tensor names tell (a PromptStereo state dict).
    pru_init and zero_init prompt blocks leave no trace in the names: they come from
    the stored config or the preset."""
    has = lambda prefix: any(k.startswith(prefix) for k in state)
    gru = has("update_block.gru.")
    v = dict(recurrent_unit="convgru" if gru else "pru",
             structure_prompt=has("update_block.structure_encoder."),
             fusion="aif" if has("conf.") else "none")
    if not gru:
        merged = "update_block.stereo_pru.0.resConfUnitPrompt.0.conv.weight"
        if merged in state:
            f = state[merged].shape[0]
            v.update(prompt_block="merged",
                     motion_prompt=state[merged].shape[1] // f - int(v["structure_prompt"]) == 1)
        else:
            v["motion_prompt"] = has("update_block.stereo_pru.0.resConfUnitMotion.")
    return v


def check_variant(stored: Mapping, wanted: PromptStereoConfig, source) -> None:
    """Refuse to load a checkpoint of one architecture variant into another, naming
    each differing field (`stored`: the checkpoint's fields)."""
    diff = [f"{k}: checkpoint {stored[k]!r}, requested {getattr(wanted, k)!r}"
            for k in VARIANT_FIELDS if k in stored and _norm(stored[k]) != _norm(getattr(wanted, k))]
    if diff:
        raise ck.CheckpointError(f"{source} is another model variant than the one requested ("
                                 + "; ".join(diff) + ")")


def _norm(v):
    return tuple(v) if isinstance(v, list) else v


def stored_config(path) -> Optional[PromptStereoConfig]:
    """The ps-jax config a .safetensors export carries in its metadata, if any."""
    path = Path(path)
    if path.suffix != ".safetensors":
        return None
    from safetensors import safe_open
    with safe_open(str(path), "np") as f:
        meta = f.metadata() or {}
    return config_from_json(meta["ps_jax_config"]) if "ps_jax_config" in meta else None


def infer_config(state: Mapping[str, np.ndarray], preset=None, max_disp: Optional[int] = None) -> PromptStereoConfig:
    """Config of a PromptStereo (or DAv2) state dict.

    Widths come from tensor shapes; the head count and the intermediate layers are
    not in the weights: they come from `preset`, else from a named preset with the
    same shapes, else from the DINOv2 presets of that width. max_disp is an option.
    """
    dav2 = is_dav2(state)
    pre = "" if dav2 else "fnet."
    head = "depth_head" if dav2 else "fnet.mono_head"

    def shape(k):
        key = pre + k if not k.startswith(("fnet.", "depth_head", "stem", "classifier", "feat")) else k
        if key not in state:
            raise ck.CheckpointError(f"checkpoint lacks {key}, cannot infer the config")
        return state[key].shape

    embed = shape("pretrained.pos_embed")[-1]
    depth = len({m.group(1) for k in state for m in [re.match(rf"{pre}pretrained\.blocks\.(\d+)\.", k)] if m})
    features = state[f"{head}.scratch.layer1_rn.weight"].shape[0]
    out_ch = tuple(state[f"{head}.projects.{i}.weight"].shape[0] for i in range(4))
    fields = dict(features=features, out_channels=out_ch)
    if not dav2:
        fields["feat_dim"] = tuple(state[f"fnet.feat_transfer.conv{s}x.0.weight"].shape[0] for s in (4, 8, 16, 32))
        fields["stem_dim"] = tuple(state[f"stem.{k}.0.conv.weight"].shape[0] for k in range(5))
        fields["gwc_group"] = state["classifier.weight"].shape[1]
    base = None
    if preset is not None:
        base = get_config(preset)
    else:
        for cfg in PRESETS.values():
            if (cfg.vit.embed_dim, cfg.vit.depth) == (embed, depth) and all(
                    getattr(cfg, k) == v for k, v in fields.items()):
                base = cfg
                break
    if base is None:
        if embed not in _HEADS or depth not in _LAYERS:
            raise ck.CheckpointError(
                f"cannot infer the attention heads / intermediate layers of a ViT with embed_dim {embed} "
                f"and depth {depth}: pass a preset ({', '.join(PRESETS)}) or a config object")
        vit = ViTConfig(embed, depth, _HEADS[embed], layers=_LAYERS[depth])
        base = PRESETS["vitl"].replace(vit=vit)
    vit = base.vit if base.vit.embed_dim == embed and base.vit.depth == depth else dataclasses.replace(
        base.vit, embed_dim=embed, depth=depth)
    if not dav2:
        variant = infer_variant(state)
        if preset is not None:
            check_variant(variant, base, "the checkpoint")
        fields.update(variant)
    cfg = base.replace(vit=vit, **fields)
    if max_disp is not None:
        cfg = cfg.replace(max_disp=int(max_disp))
    return cfg


@functools.lru_cache(maxsize=8)
def reference_shapes(cfg: PromptStereoConfig):
    """The param tree of `cfg` as ShapeDtypeStructs (no compute; traced once per
    config: callers only read it)."""
    return jax.eval_shape(lambda: init_params(cfg, jax.random.PRNGKey(0)))


def torch_shapes(cfg: PromptStereoConfig) -> Dict[str, Tuple[int, ...]]:
    """{torch state_dict key: torch-layout shape} of `cfg` (no compute)."""
    out = {}
    for path, s in ck.flatten(reference_shapes(cfg)).items():
        key = ck.path_to_torch_key(path)
        out[key] = tuple(ck._to_torch(key, np.broadcast_to(np.float32(0), s.shape)).shape)
    return out


def torch_default_init(shapes: Mapping[str, Tuple[int, ...]], keys=None, seed: int = 0) -> Dict[str, np.ndarray]:
    """PyTorch's default initialisation in numpy of `keys` (default: all) of a
    {torch key: torch shape} table, for Conv / ConvTranspose / Linear weights and
    biases and norm weights / biases.

    Weights and biases are U(-b, b), b = 1/sqrt(weight.shape[1] * prod(kernel)),
    torch's fan_in for all three layer kinds (`layers.torch_uniform` computes the same
    from the Flax shapes); norms are 1 / 0. Each tensor draws from its own stream
    (seed, crc32 of the key), so a value does not depend on which other keys are
    asked for. A key of another kind (pos_embed, cls_token, ...) raises KeyError.
    """
    import zlib
    out = {}
    for key in (shapes if keys is None else keys):
        shape = shapes[key]
        weight = key[:-len("bias")] + "weight" if key.endswith("bias") else key
        if ck._LN.search(weight) and len(shape) == 1:
            out[key] = (np.ones if key == weight else np.zeros)(shape, np.float32)
            continue
        if not key.endswith(("weight", "bias")) or len(shapes.get(weight, ())) < 2:
            raise KeyError(f"no PyTorch default initialisation known for {key} {tuple(shape)}")
        bound = 1.0 / np.sqrt(max(int(np.prod(shapes[weight][1:])), 1))
        rng = np.random.default_rng([seed, zlib.crc32(key.encode())])
        out[key] = rng.uniform(-bound, bound, shape).astype(np.float32)
    return out


def fresh_state_dict(cfg: PromptStereoConfig, keys, seed: int = 0) -> Dict[str, np.ndarray]:
    """Freshly initialised tensors (torch layout) for `keys` of `cfg`'s state_dict.

    In numpy where every key is a conv / linear / norm tensor (well under a second);
    else through Flax's init, which takes minutes on a CPU: eager, it dispatches every
    op of a forward pass one by one; jitted, XLA:CPU compiles ~400 RNG kernels
    (measured slower still: 428 s against 154 s eager for the tiny preset)."""
    shapes = torch_shapes(cfg)
    try:
        return torch_default_init(shapes, keys, seed)
    except KeyError:
        full = ck.params_to_state_dict(init_params(cfg, jax.random.PRNGKey(seed)))
        return {k: full[k] for k in keys}


def params_from_state_dict(state, cfg: PromptStereoConfig):
    return ck.state_dict_to_params(state, reference_shapes(cfg))


def init_from_dav2(dav2_state: Mapping[str, np.ndarray], cfg: PromptStereoConfig, seed: int = 0):
    """A fresh PromptStereo initialised as the original training starts: ViT and mono
    head from DAv2, the stereo head a copy of its depth head, PRU level i from
    refinenet{i+1} (unless `cfg.pru_init` is "random" or the unit is a ConvGRU);
    everything else PyTorch's default init (seeded)."""
    shapes = torch_shapes(cfg)
    mapped = {}
    for k, v in dav2_state.items():
        if k.startswith("pretrained."):
            mapped["fnet." + k] = v
        elif k.startswith("depth_head."):
            rest = k[len("depth_head."):]
            mapped["fnet.mono_head." + rest] = v
            mapped["fnet.stereo_head." + rest] = v
            m = re.match(r"scratch\.refinenet(\d)\.(out_conv|resConfUnit1|resConfUnit2)\.(.*)", rest)
            if m and cfg.recurrent_unit == "pru" and cfg.pru_init == "dav2":
                mapped[f"update_block.stereo_pru.{int(m.group(1)) - 1}.{m.group(2)}.{m.group(3)}"] = v
        else:
            raise ck.CheckpointError(f"unexpected tensor in the Depth Anything V2 checkpoint: {k} {tuple(v.shape)}")
    problems = [f"{k}: DAv2 {tuple(v.shape)}, model expects {shapes[k]}"
                for k, v in mapped.items() if k in shapes and tuple(v.shape) != shapes[k]]
    problems += [f"{k} {tuple(v.shape)} has no place in the model" for k, v in mapped.items() if k not in shapes]
    wanted = [k for k in shapes if k.startswith(("fnet.pretrained.", "fnet.mono_head.")) and k not in mapped]
    problems += [f"missing from the DAv2 checkpoint: {k.replace('fnet.mono_head.', 'depth_head.').replace('fnet.', '')} "
                 f"{shapes[k]}" for k in wanted]
    if problems:
        raise ck.CheckpointError("Depth Anything V2 checkpoint does not fit: " + "; ".join(problems))
    fresh = fresh_state_dict(cfg, [k for k in shapes if k not in mapped], seed)
    fresh.update(mapped)
    return ck.state_dict_to_params(fresh, reference_shapes(cfg))


def config_to_json(cfg: PromptStereoConfig) -> str:
    return json.dumps(dataclasses.asdict(cfg), indent=1)


def config_from_json(text: str) -> PromptStereoConfig:
    d = json.loads(text)
    vit = ViTConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.pop("vit").items()})
    return PromptStereoConfig(vit=vit, **{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})


def save_orbax(directory, params, cfg: PromptStereoConfig):
    """Write params (orbax) and config.json into `directory` (created; must not exist)."""
    import orbax.checkpoint as ocp
    directory = Path(directory).resolve()
    if directory.exists() and any(directory.iterdir()):
        raise FileExistsError(f"output directory is not empty: {directory}")
    directory.mkdir(parents=True, exist_ok=True)
    with ocp.StandardCheckpointer() as c:
        c.save(directory / "params", jax.tree_util.tree_map(np.asarray, params))
    (directory / "config.json").write_text(config_to_json(cfg))


def load_orbax(directory, preset=None) -> Tuple[dict, PromptStereoConfig]:
    import orbax.checkpoint as ocp
    directory = Path(directory).resolve()
    cfg_file = directory / "config.json"
    if not cfg_file.exists() or not (directory / "params").exists():
        raise FileNotFoundError(f"not a converted ps-jax checkpoint (needs config.json and params/): {directory}")
    cfg = config_from_json(cfg_file.read_text())
    if preset is not None:
        check_variant(cfg.variant(), get_config(preset), directory)
    ref = reference_shapes(cfg)
    with ocp.StandardCheckpointer() as c:
        params = c.restore(directory / "params", ref)
    return params, cfg


def save_torch(path, params, metadata: Optional[Dict[str, str]] = None,
               cfg: Optional[PromptStereoConfig] = None):
    """Export Flax params in the original layout: .safetensors (as released) or .pth.
    With `cfg`, a .safetensors also carries the ps-jax config in its metadata."""
    path = Path(path)
    state = ck.params_to_state_dict(params)
    if path.suffix == ".safetensors":
        from safetensors.numpy import save_file
        meta = dict(metadata or {"format": "pt"})
        if cfg is not None:
            meta["ps_jax_config"] = json.dumps(dataclasses.asdict(cfg))
        save_file(state, str(path), metadata=meta)
    else:
        import torch
        torch.save({k: torch.from_numpy(np.ascontiguousarray(v)) for k, v in state.items()}, str(path))
