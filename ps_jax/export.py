"""A deployable artefact: the whole inference as a serialized `jax.export` program.

`save_exported(OUT, model, height, width, batch, iters)` writes the folder OUT:

- `exported.bin`: `jax.export.Exported.serialize()` of
  `infer(weights, left, right) -> disp`, left/right float32 `[B,H,W,3]` RGB 0..255
  at exactly the exported size, disp float32 `[B,H,W]` px. Padding is INCLUDED: the
  program pads to a multiple of 32 as the original evaluation does (replicate, split
  evenly) and crops back, so it takes the raw images of that size.
- `weights.safetensors`: the parameters, one tensor per Flax path joined with "/"
  (the flat dict `safetensors.numpy.load_file` returns is the `weights` argument).
  The weights are an argument, not constants baked into the program: the program
  stays small (ViT-L's 1.3 GB of float32 would otherwise sit inside the serialized
  module, near protobuf's 2 GB limit) and loads without constant folding.
- `meta.json`: format, input shape, iterations, dtype, platforms, config.

The folder appears whole or not at all (written beside OUT, then renamed).
Running it needs jax (and safetensors), not this package's model code.
"""
from __future__ import annotations

import dataclasses
import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Dict, Optional, Sequence, Tuple

import jax
import jax.numpy as jnp
import numpy as np

from . import tree

FORMAT = "ps-jax-export/1"
EXPORTED, WEIGHTS, META = "exported.bin", "weights.safetensors", "meta.json"


def flat_weights(params) -> Dict[str, np.ndarray]:
    """Nested param dict -> {"a/b/kernel": float32 array}."""
    return {"/".join(p): np.ascontiguousarray(np.asarray(v, np.float32))
            for p, v in tree.flatten(params).items()}


def _nest(flat: Dict[str, jax.Array]):
    return tree.unflatten({tuple(k.split("/")): v for k, v in flat.items()})


def export_model(model, height: int, width: int, batch: int = 1, iters: Optional[int] = None,
                 platforms: Optional[Sequence[str]] = None) -> jax.export.Exported:
    """`jax.export` of the inference of `model` (a `ps_jax.Model`) for raw inputs
    float32 `[batch,height,width,3]`; `platforms` e.g. ("cpu", "cuda") (default: the
    current backend)."""
    from .api import MIN_SIZE, pad_amounts
    from .input_scale import disparity_to_input, resize_images
    from .model import forward
    from .polish import polish
    if min(height, width) < MIN_SIZE:
        raise ValueError(f"export size must be at least {MIN_SIZE}x{MIN_SIZE}, got {height}x{width}")
    iters = int(getattr(model, "iters", 32)) if iters is None else iters
    if batch < 1 or iters < 1:
        raise ValueError(f"batch and iters must be >= 1, got batch {batch}, iters {iters}")
    cfg = model.config
    # the model's input scale is part of the program: the same resizes as Model.predict
    sh, sw = model.network_size(height, width)
    if min(sh, sw) < MIN_SIZE:
        raise ValueError(f"at input scale {model.input_scale:g} a {height}x{width} input becomes {sh}x{sw}, "
                         f"below the {MIN_SIZE}x{MIN_SIZE} pixels the network needs")
    (t, b), (l, r) = pad_amounts(sh, sw)
    pad = ((0, 0), (t, b), (l, r), (0, 0))
    polish_cfg = getattr(model, "polish", None)

    def infer(weights, left, right):
        params = _nest(weights)
        given = (left, right)
        if (sh, sw) != (height, width):
            left, right = resize_images(left, sh, sw), resize_images(right, sh, sw)
        disp = forward(params, cfg, jnp.pad(left, pad, mode="edge"), jnp.pad(right, pad, mode="edge"),
                       iters)["disp"]
        disp = disp[:, t:t + sh, l:l + sw].astype(jnp.float32)
        disp = disparity_to_input(disp, height, width)
        # the model's polish is part of the program too
        return disp if polish_cfg is None else polish(*given, disp, polish_cfg)[0]

    weights = {k: jax.ShapeDtypeStruct(v.shape, jnp.float32) for k, v in flat_weights(model.params).items()}
    image = jax.ShapeDtypeStruct((batch, height, width, 3), jnp.float32)
    plats = tuple(platforms) if platforms else None
    return jax.export.export(jax.jit(infer), platforms=plats)(weights, image, image)


def _write(path: Path, data: bytes) -> None:
    with open(path, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def save_exported(out, model, height: int, width: int, batch: int = 1, iters: Optional[int] = None,
                  platforms: Optional[Sequence[str]] = None) -> Path:
    """Export `model` and write the folder `out` (must not exist) atomically."""
    from safetensors.numpy import save as st_save
    from .convert import config_to_json
    out = Path(out)
    if out.exists():
        raise FileExistsError(f"output exists, not overwriting: {out}")
    iters = int(getattr(model, "iters", 32)) if iters is None else iters
    exp = export_model(model, height, width, batch, iters, platforms)
    meta = dict(format=FORMAT, input_shape=[batch, height, width, 3], input_dtype="float32",
                output_shape=[batch, height, width], iters=iters, dtype=model.config.dtype,
                input_scale=model.input_scale,
                polish=None if getattr(model, "polish", None) is None else dataclasses.asdict(model.polish),
                platforms=list(exp.platforms), padding="included (replicate to a multiple of 32, cropped back)",
                name=getattr(model, "name", "promptstereo"),
                config=json.loads(config_to_json(model.config)))
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent))
    try:
        _write(tmp / EXPORTED, bytes(exp.serialize()))
        _write(tmp / WEIGHTS, st_save(flat_weights(model.params), metadata={"format": FORMAT}))
        _write(tmp / META, json.dumps(meta, indent=1).encode())
        _fsync_dir(tmp)
        os.rename(tmp, out)  # atomic; fails rather than replace if `out` appeared meanwhile
        _fsync_dir(out.parent)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out


@dataclasses.dataclass(frozen=True)
class ExportedModel:
    """A loaded artefact: `exported_model(left, right) -> disp` (numpy)."""

    exported: jax.export.Exported
    weights: Dict[str, jax.Array]
    meta: dict
    # One jitted wrapper per artefact, so repeated calls reuse the compiled program.
    _fn: object = dataclasses.field(init=False, repr=False, compare=False)

    def __post_init__(self):
        object.__setattr__(self, "_fn", jax.jit(self.exported.call))

    @property
    def input_shape(self) -> Tuple[int, ...]:
        return tuple(self.meta["input_shape"])

    def _prepare(self, name: str, x) -> Tuple[np.ndarray, bool]:
        x = np.asarray(x)
        want = self.input_shape
        single = x.ndim == 3 and want[0] == 1
        shape = (1,) + x.shape if single else x.shape
        if shape != want:
            raise ValueError(f"{name} image has shape {tuple(x.shape)}; this export takes "
                             f"{want} (batch, height, width, RGB) or {want[1:]} for batch 1; "
                             "export again for another size")
        if not (x.dtype == np.uint8 or np.issubdtype(x.dtype, np.floating)):
            raise ValueError(f"{name} image must be uint8 or float (RGB 0..255), got dtype {x.dtype}")
        x = np.asarray(x, np.float32).reshape(want)
        if not np.all(np.isfinite(x)):
            raise ValueError(f"{name} image contains NaN or inf")
        return x, single

    def __call__(self, left, right) -> np.ndarray:
        """left/right `[B,H,W,3]` (or `[H,W,3]` for batch 1) RGB 0..255 at the exported
        size -> float32 disparity `[B,H,W]` (or `[H,W]`)."""
        left, single = self._prepare("left", left)
        right, _ = self._prepare("right", right)
        disp = np.asarray(self._fn(self.weights, left, right))
        return disp[0] if single else disp


def load_exported(path) -> ExportedModel:
    """Read a folder written by `save_exported` / `ps-jax export`."""
    from safetensors.numpy import load_file
    path = Path(path)
    for name in (EXPORTED, WEIGHTS, META):
        if not (path / name).is_file():
            raise FileNotFoundError(f"not a ps-jax export (needs {EXPORTED}, {WEIGHTS}, {META}): {path}")
    meta = json.loads((path / META).read_text())
    if meta.get("format") != FORMAT:
        raise ValueError(f"unknown export format {meta.get('format')!r} in {path / META} (expected {FORMAT})")
    exported = jax.export.deserialize(bytearray((path / EXPORTED).read_bytes()))
    weights = {k: jnp.asarray(v) for k, v in load_file(str(path / WEIGHTS)).items()}
    return ExportedModel(exported, weights, meta)
