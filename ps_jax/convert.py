"""Model weight files, read, written and converted: official PromptStereo
(.safetensors / .pth), Depth Anything V2 (.pth), converted orbax directories; config inference from tensor shapes; the
original training's initialisation from a DAv2 checkpoint; export back to torch.
The key rules are `torch_layout.py`; training-state checkpoints are
`train/checkpoints.py`."""
from __future__ import annotations

import collections.abc
import dataclasses
import functools
import json
import os
import re
from pathlib import Path
from typing import Dict, Mapping, Optional, Tuple

import jax
import numpy as np

from . import torch_layout as ck
from . import tree
from .config import PRESETS, VARIANT_FIELDS, VIT_PRESETS, PromptStereoConfig, ViTConfig, get_config

_HEADS = {v.embed_dim: v.num_heads for v in VIT_PRESETS.values()}
_LAYERS = {v.depth: v.layers for v in VIT_PRESETS.values()}


def _first_line(e) -> str:
    lines = str(e).strip().splitlines()
    return lines[0][:300] if lines else type(e).__name__


def _load_torch_file(path: Path):
    try:
        import torch
    except ImportError as e:  # pragma: no cover - depends on the environment
        raise ImportError(f"reading {path.name} needs torch: pip install 'ps-jax[torch]'") from e
    import pickle
    with open(path, "rb") as f:
        magic = f.read(4)
    if not (magic.startswith(b"PK\x03\x04") or magic[:1] == b"\x80"):  # torch's zip format, or a legacy pickle
        raise ck.CheckpointError(f"{path}: not a torch checkpoint (neither a zip archive nor a pickle; "
                                 f"starts with {magic!r})")
    try:
        return torch.load(str(path), map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as e:
        m = re.search(r"GLOBAL (\S+)", str(e))
        if m or "weights only" in str(e).lower():
            what = f" ({m.group(1)})" if m else ""
            raise ck.CheckpointError(
                f"{path}: torch.load(weights_only=True) refuses this file: it holds Python objects other than "
                f"tensors{what}; not loaded, since unpickling them could run code") from None
        raise ck.CheckpointError(f"{path}: not a torch checkpoint ({_first_line(e)})") from None
    except (RuntimeError, EOFError, OSError, ValueError, AttributeError) as e:
        raise ck.CheckpointError(f"{path}: not a readable torch checkpoint ({_first_line(e)})") from None


def check_finite(state: Mapping[str, np.ndarray], source) -> None:
    """Raise CheckpointError naming every tensor of ``state`` that holds a NaN/inf."""
    bad = [f"{k} ({int(np.sum(~np.isfinite(v)))} of {v.size})" for k, v in state.items()
           if np.issubdtype(np.asarray(v).dtype, np.inexact) and not np.all(np.isfinite(v))]
    if bad:
        raise ck.CheckpointError(f"{source}: non-finite values (NaN/inf) in {len(bad)} tensors: " + ", ".join(bad[:10])
                                 + (", ..." if len(bad) > 10 else ""))


_ST_DTYPES = {"F64": np.float64, "F32": np.float32, "F16": np.float16, "I64": np.int64, "I32": np.int32,
              "I16": np.int16, "I8": np.int8, "U8": np.uint8, "BOOL": np.bool_}


class SafetensorsState(collections.abc.Mapping):
    """The tensors of a .safetensors file as a read-only mapping {key: float32 numpy
    array}, each read from the file when asked for and not kept.

    The safetensors library checks the file (header, offsets, size); the bytes of each
    tensor are then read with one positioned read instead of through the library's
    memory map, whose pages would stay resident beside the model's own arrays and
    double the peak memory of loading a ViT-L checkpoint."""

    def __init__(self, path):
        from safetensors import safe_open

        self._path = str(path)
        with safe_open(self._path, "np"):
            pass  # validates the header against the file; raises SafetensorError if damaged
        with open(self._path, "rb") as f:
            n = int.from_bytes(f.read(8), "little")
            header = json.loads(f.read(n))
        header.pop("__metadata__", None)
        self._base = 8 + n
        keys = list(header)
        # a DataParallel save: drop its `module.` prefix
        prefix = "module." if keys and all(k.startswith("module.") for k in keys) else ""
        self._entries = {k[len(prefix):]: header[k] for k in keys}

    def __getitem__(self, key: str) -> np.ndarray:
        e = self._entries[key]
        start, stop = e["data_offsets"]
        if e["dtype"] == "BF16":
            import ml_dtypes

            dtype = ml_dtypes.bfloat16
        elif e["dtype"] in _ST_DTYPES:
            dtype = _ST_DTYPES[e["dtype"]]
        else:
            raise ck.CheckpointError(f"{self._path}: tensor {key} has dtype {e['dtype']}, which ps-jax does not read")
        fd = os.open(self._path, os.O_RDONLY)
        try:
            data = os.pread(fd, stop - start, self._base + start)
        finally:
            os.close(fd)
        if len(data) != stop - start:
            raise ck.CheckpointError(f"{self._path}: tensor {key} is cut short ({len(data)} of {stop - start} bytes)")
        return np.frombuffer(data, dtype).reshape(e["shape"]).astype(np.float32)

    def shape(self, key: str) -> tuple:
        """The tensor's shape, from the header (nothing read)."""
        return tuple(self._entries[key]["shape"])

    def __iter__(self):
        return iter(self._entries)

    def __len__(self) -> int:
        return len(self._entries)


def read_state_dict(path) -> Dict[str, np.ndarray]:
    """A torch checkpoint file -> {key: float32 numpy array}.

    .safetensors is read without torch; .pth/.pt need torch (the `torch` extra).
    A wrapper dict ({"state_dict": ...} / {"model": ...}) and a DDP `module.`
    prefix are unwrapped. A file that does not read (truncated, another format, a
    pickle that weights_only refuses) or holds a NaN/inf tensor raises
    CheckpointError naming the file (and the tensors).
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"checkpoint not found: {path}")
    if path.is_dir():
        raise ck.CheckpointError(f"{path} is a folder, not a checkpoint file")
    if path.suffix == ".safetensors":
        try:
            state = SafetensorsState(path)
        except Exception as e:  # SafetensorError (not exported as a stable type), OSError
            raise ck.CheckpointError(f"{path}: not a readable .safetensors file ({_first_line(e)})") from None
        if not len(state):
            raise ck.CheckpointError(f"{path}: holds no tensors")
        check_finite(state, path)
        return state
    elif path.suffix in (".pth", ".pt", ".bin", ".ckpt"):
        obj = _load_torch_file(path)
        for k in ("state_dict", "model", "module"):
            if isinstance(obj, dict) and k in obj and isinstance(obj[k], dict):
                obj = obj[k]
        if not isinstance(obj, dict):
            raise ck.CheckpointError(f"{path}: holds a {type(obj).__name__}, not a state dict of tensors")
        state = {k: v.detach().float().numpy() for k, v in obj.items() if hasattr(v, "detach")}
    else:
        raise ValueError(f"unknown checkpoint format {path.suffix!r} ({path}): "
                         "expected .safetensors, .pth or a converted directory")
    if not state:
        raise ck.CheckpointError(f"{path}: holds no tensors")
    if all(k.startswith("module.") for k in state):
        state = {k[len("module."):]: v for k, v in state.items()}
    state = {k: np.asarray(v, np.float32) for k, v in state.items()}
    check_finite(state, path)
    return state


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
    features = shape(f"{head}.scratch.layer1_rn.weight")[0]
    out_ch = tuple(shape(f"{head}.projects.{i}.weight")[0] for i in range(4))
    fields = dict(features=features, out_channels=out_ch)
    if not dav2:
        fields["feat_dim"] = tuple(shape(f"fnet.feat_transfer.conv{s}x.0.weight")[0] for s in (4, 8, 16, 32))
        fields["stem_dim"] = tuple(shape(f"stem.{k}.0.conv.weight")[0] for k in range(5))
        fields["gwc_group"] = shape("classifier.weight")[1]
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
    config, or read from the trace cache of an earlier process: callers only read it)."""
    from . import trace_cache
    return trace_cache.param_shapes(cfg)


def torch_shapes(cfg: PromptStereoConfig) -> Dict[str, Tuple[int, ...]]:
    """{torch state_dict key: torch-layout shape} of `cfg` (no compute)."""
    out = {}
    for path, s in tree.flatten(reference_shapes(cfg)).items():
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
    """Freshly initialised tensors (torch layout) for `keys` of `cfg`'s state_dict:
    PyTorch's defaults by key where every key is a conv / linear / norm tensor, else
    the whole `init_params` (both drawn in numpy, no compile)."""
    shapes = torch_shapes(cfg)
    try:
        out = torch_default_init(shapes, keys, seed)
    except KeyError:
        from .model import init_params  # imports Flax: only when a checkpoint lacks tensors
        full = ck.params_to_state_dict(init_params(cfg, seed))
        return {k: full[k] for k in keys}
    if cfg.prompt_block == "zero_init":  # the prompt blocks' 1x1 output starts at zero
        zero = re.compile(r"^update_block\.stereo_pru\.0\.resConfUnit(Structure|Motion)\.1\.")
        out = {k: np.zeros_like(v) if zero.match(k) else v for k, v in out.items()}
    return out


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


class DeferredParams:
    """A checked .safetensors checkpoint whose tensors are converted when `load()` is
    first called: `load_model` has read every tensor once (NaN/inf refused), matched
    every key and shape against the model, and holds only the header, so a process
    can compile its first program before the weights take their memory (the
    compilation's peak and the weights' no longer add up). `shapes`: the param tree
    as float32 ShapeDtypeStructs, the tree `load()` returns."""

    def __init__(self, state: "SafetensorsState", cfg: PromptStereoConfig, path: Path):
        self._state, self._reference, self.path = state, reference_shapes(cfg), Path(path)
        ck.check_fits(state, self._reference)  # a misfit is refused here, from the header
        self.shapes = tree.unflatten({p: jax.ShapeDtypeStruct(v.shape, np.float32)
                                      for p, v in tree.flatten(self._reference).items()})
        self._stamp = _file_stamp(self.path)

    def load(self) -> dict:
        """The Flax params (device arrays); CheckpointError if the file changed since
        it was checked (another file, size or modification time)."""
        if _file_stamp(self.path) != self._stamp:
            raise ck.CheckpointError(f"{self.path} changed after it was loaded and checked; load it again")
        return ck.state_dict_to_params(self._state, self._reference)


def _file_stamp(path: Path):
    try:
        st = os.stat(path)
    except OSError:
        return None
    return st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns


def load_params(path, preset=None, max_disp: Optional[int] = None, seed: int = 0, defer: bool = False
                ) -> Tuple[dict, PromptStereoConfig, str]:
    """Any checkpoint -> ``(params, config, kind)``; the one dispatch over the file kinds.

    ``kind`` is ``"orbax"`` (a folder written by `save_orbax`), ``"promptstereo"``
    (official or exported .safetensors / .pth; an export's stored config is used,
    checked against ``preset``) or ``"dav2"`` (a Depth Anything V2 .pth: the
    original training's initialisation, seeded by ``seed``). ``preset`` (a name or
    a config object) supplies what the shapes cannot tell and refuses another
    variant; ``max_disp`` overrides the range. ``defer``: a PromptStereo
    .safetensors comes back as `DeferredParams` (every check done, nothing converted).
    """
    path = Path(path)
    if path.is_dir():
        params, cfg = load_orbax(path, preset)
        kind = "orbax"
        if preset is not None:
            cfg = get_config(preset).replace(max_disp=cfg.max_disp)
    else:
        state = read_state_dict(path)
        stored = None if is_dav2(state) else stored_config(path)
        if stored is not None:  # a ps-jax export: its own config, checked against the request
            if preset is not None:
                check_variant(stored.variant(), get_config(preset), path)
            cfg = stored
        else:
            cfg = infer_config(state, preset, max_disp)
        if is_dav2(state):
            params, kind = init_from_dav2(state, cfg, seed), "dav2"
        elif defer and isinstance(state, SafetensorsState):
            params, kind = DeferredParams(state, cfg, path), "promptstereo"
        else:
            params, kind = params_from_state_dict(state, cfg), "promptstereo"
    if max_disp is not None:
        cfg = cfg.replace(max_disp=int(max_disp))
    return params, cfg, kind


def check_same_weights(cfg: PromptStereoConfig, wanted: PromptStereoConfig, source) -> None:
    """Refuse a loaded config whose weight fields (not the runtime ones) differ from
    ``wanted``'s, naming each field."""
    have, want = weight_fields(cfg), weight_fields(wanted)
    diff = [f"{k}: checkpoint {json.dumps(have.get(k))}, requested {json.dumps(want.get(k))}"
            for k in sorted(set(have) | set(want)) if have.get(k) != want.get(k)]
    if diff:
        raise ck.CheckpointError(f"{source} holds another model than the one requested (" + "; ".join(diff) + ")")


def config_to_json(cfg: PromptStereoConfig) -> str:
    return json.dumps(dataclasses.asdict(cfg), indent=1)


def config_from_json(text: str) -> PromptStereoConfig:
    d = json.loads(text)
    vit = ViTConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.pop("vit").items()})
    return PromptStereoConfig(vit=vit, **{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})


# fields the weights were trained with (not max_disp, which the '576' checkpoints change, nor runtime options)
_RUNTIME = ("max_disp", "dtype", "lookup", "remat", "unroll", "detach_backbone")
CHECKSUM_FILE = "params.sha256"


def params_sha256(params) -> str:
    """sha256 over every leaf in sorted path order: path, dtype, shape, then the bytes (C order)."""
    import hashlib
    h = hashlib.sha256()
    for path, v in sorted(tree.flatten(params).items()):
        a = np.ascontiguousarray(np.asarray(v))
        h.update(f"{'/'.join(path)}|{a.dtype.str}|{a.shape}\n".encode())
        h.update(memoryview(a).cast("B"))
    return h.hexdigest()


def weight_fields(cfg: PromptStereoConfig) -> dict:
    """The config's fields that decide the weights (all but max_disp and the runtime options), JSON values."""
    d = dataclasses.asdict(cfg)
    return json.loads(json.dumps({k: v for k, v in d.items() if k not in _RUNTIME}))


def _write_synced(path: Path, text: str) -> None:
    with open(path, "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())


def save_orbax(directory, params, cfg: PromptStereoConfig):
    """Write params (orbax), config.json and params.sha256 into `directory` (created;
    must not exist or be empty).

    Built in a hidden sibling folder and renamed into place at the end, so the folder
    appears complete or not at all; a killed conversion leaves only the hidden
    folder, which the next conversion to the same place removes.
    """
    import shutil

    import orbax.checkpoint as ocp
    from . import fileio
    directory = Path(directory).resolve()
    if directory.exists() and (not directory.is_dir() or any(directory.iterdir())):
        raise FileExistsError(f"output directory is not empty: {directory}")
    check_finite({"/".join(p): np.asarray(v) for p, v in tree.flatten(params).items()}, "params to save")
    directory.parent.mkdir(parents=True, exist_ok=True)
    fileio.clean_stale_tmp(directory)
    tmp = directory.parent / f".{directory.name}.{os.getpid()}.tmp"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    try:
        host = jax.tree_util.tree_map(np.asarray, params)
        with ocp.StandardCheckpointer() as c:
            c.save(tmp / "params", host)
        _write_synced(tmp / "config.json", config_to_json(cfg))
        _write_synced(tmp / CHECKSUM_FILE, json.dumps({"sha256": params_sha256(host), "config": weight_fields(cfg)},
                                                      indent=1))
        if directory.exists():
            directory.rmdir()  # empty (checked above)
        os.rename(tmp, directory)
        fileio.fsync_dir(directory.parent)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def _stored_shapes(params_dir: Path) -> Dict[Tuple[str, ...], tuple]:
    import orbax.checkpoint as ocp
    with ocp.StandardCheckpointer() as c:
        meta = c.metadata(params_dir)
    saved = getattr(getattr(meta, "item_metadata", meta), "tree", None)
    if saved is None:
        saved = getattr(meta, "item_metadata", meta)
    return {p: tuple(v.shape) for p, v in tree.flatten(saved).items()}


def validate_config(cfg: PromptStereoConfig, shapes: Mapping[Tuple[str, ...], tuple], source) -> None:
    """Check a config against stored array shapes (Flax paths -> shapes); raise
    CheckpointError naming each contradicting field (and each mis-shaped array)."""
    problems = []
    v = cfg.vit
    if v.embed_dim % v.num_heads:
        problems.append(f"vit.num_heads={v.num_heads} does not divide vit.embed_dim={v.embed_dim}")
    if len(v.layers) != 4 or list(v.layers) != sorted(set(v.layers)) or not all(0 <= i < v.depth for i in v.layers):
        problems.append(f"vit.layers={list(v.layers)} must be 4 increasing block indices below vit.depth={v.depth}")
    if not (np.isfinite(v.ln_eps) and v.ln_eps > 0):
        problems.append(f"vit.ln_eps={v.ln_eps} must be a positive number")
    # what the shapes tell: widths, depth, gwc_group (infer_config reads them from the arrays)
    torch_shapes = {}
    for p, shp in shapes.items():
        key = ck.path_to_torch_key(p)
        torch_shapes[key] = np.broadcast_to(np.float32(0), ck._to_torch(key, np.empty(shp, np.float32)).shape)
    try:
        told = infer_config(torch_shapes, preset=cfg)
    except ck.CheckpointError as e:
        raise ck.CheckpointError(f"{source}: {e}") from None
    pairs = [("vit.embed_dim", v.embed_dim, told.vit.embed_dim), ("vit.depth", v.depth, told.vit.depth)]
    pairs += [(f, getattr(cfg, f), getattr(told, f)) for f in ("features", "out_channels", "feat_dim", "stem_dim",
                                                               "gwc_group")]
    problems += [f"{f}={a} but the stored arrays give {b}" for f, a, b in pairs if a != b]
    if not problems:
        try:
            ref = {p: tuple(x.shape) for p, x in tree.flatten(reference_shapes(cfg)).items()}
        except ValueError as e:  # the config itself is invalid (PromptStereoConfig's own checks)
            raise ck.CheckpointError(f"{source}: {e}") from None
        missing = sorted(set(ref) - set(shapes))
        extra = sorted(set(shapes) - set(ref))
        shaped = [f"{'/'.join(p)} stored {shapes[p]}, config expects {ref[p]}" for p in ref
                  if p in shapes and shapes[p] != ref[p]]
        if missing:
            problems.append(f"{len(missing)} arrays the config expects are not stored ({'/'.join(missing[0])}, ...)")
        if extra:
            problems.append(f"{len(extra)} stored arrays the config does not expect ({'/'.join(extra[0])}, ...)")
        problems += shaped[:5]
    if problems:
        raise ck.CheckpointError(f"{source}: config.json contradicts the stored params: " + "; ".join(problems))


def load_orbax(directory, preset=None) -> Tuple[dict, PromptStereoConfig]:
    """A folder written by save_orbax -> (params, config).

    Refused with a CheckpointError naming the problem: config.json unreadable or
    contradicting the stored shapes (or the fields recorded at conversion in
    params.sha256), arrays that do not read back, a NaN/inf tensor, a params
    checksum that differs from the one stored (flipped bytes). Folders written
    before the checksum existed load without that one check. With `preset`, a
    checkpoint of another architecture variant is refused naming the field.
    """
    import orbax.checkpoint as ocp
    directory = Path(directory).resolve()
    cfg_file = directory / "config.json"
    if not cfg_file.exists() or not (directory / "params").exists():
        raise FileNotFoundError(f"not a converted ps-jax checkpoint (needs config.json and params/): {directory}")
    try:
        cfg = config_from_json(cfg_file.read_text())
    except (ValueError, TypeError, KeyError, AttributeError) as e:  # JSON, unknown/missing field, invalid value
        raise ck.CheckpointError(f"{cfg_file}: not a valid model config ({_first_line(e)})") from None
    if preset is not None:
        check_variant(cfg.variant(), get_config(preset), directory)
    recorded = None
    sum_file = directory / CHECKSUM_FILE
    if sum_file.exists():
        try:
            recorded = json.loads(sum_file.read_text())
            recorded["sha256"], recorded["config"]
        except (ValueError, KeyError, TypeError) as e:
            raise ck.CheckpointError(f"{sum_file}: unreadable ({_first_line(e)})") from None
        now = weight_fields(cfg)
        changed = [f"{k}: {json.dumps(recorded['config'].get(k))} at conversion, {json.dumps(now.get(k))} now"
                   for k in sorted(set(now) | set(recorded["config"])) if now.get(k) != recorded["config"].get(k)]
        if changed:
            raise ck.CheckpointError(f"{cfg_file}: differs from the config the params were written with: "
                                     + "; ".join(changed))
    try:
        shapes = _stored_shapes(directory / "params")
    except Exception as e:  # orbax raises many types for damaged metadata
        raise ck.CheckpointError(f"{directory / 'params'}: unreadable array metadata ({_first_line(e)})") from None
    validate_config(cfg, shapes, directory)
    ref = reference_shapes(cfg)
    try:
        with ocp.StandardCheckpointer() as c:
            params = c.restore(directory / "params", ref)
    except Exception as e:  # tensorstore / orbax: truncated or damaged chunks
        raise ck.CheckpointError(f"{directory / 'params'}: arrays do not read back ({_first_line(e)})") from None
    params = jax.tree_util.tree_map(np.asarray, params)
    check_finite(ck.params_to_state_dict(params), directory)
    if recorded is not None and params_sha256(params) != recorded["sha256"]:
        raise ck.CheckpointError(f"{directory}: params checksum differs from {CHECKSUM_FILE} "
                                 "(the array files changed after conversion: damaged or edited)")
    return params, cfg


def save_torch(path, params, metadata: Optional[Dict[str, str]] = None,
               cfg: Optional[PromptStereoConfig] = None):
    """Export Flax params in the original layout: .safetensors (as released) or .pth.

    Written to a hidden temporary file beside ``path``, fsynced and renamed (the
    file appears whole or not at all, with ordinary permissions); non-finite
    params are refused. With `cfg`, a .safetensors also carries the ps-jax config in
    its metadata.
    """
    from . import fileio
    path = Path(path)
    state = ck.params_to_state_dict(params)
    check_finite(state, "params to export")
    if path.suffix == ".safetensors":
        from safetensors.numpy import save
        meta = dict(metadata or {"format": "pt"})
        if cfg is not None:
            meta["ps_jax_config"] = json.dumps(dataclasses.asdict(cfg))
        data = save(state, metadata=meta)
        with fileio.atomic_write(path, "wb") as f:
            f.write(data)
    else:
        import torch
        with fileio.atomic_write(path, "wb") as f:
            # np.array copies: arrays read back from jax are read-only, torch wants writable memory
            torch.save({k: torch.from_numpy(np.array(v, np.float32)) for k, v in state.items()}, f)
