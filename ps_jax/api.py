"""Public surface: `load_model(...)` and `Model.predict(left, right)`."""
from __future__ import annotations

import functools
from importlib import resources
from pathlib import Path
from typing import Optional, Tuple

import jax
import jax.numpy as jnp
import numpy as np

from . import compile_cache, convert
from .config import PromptStereoConfig, get_config
from .model import forward, init_params

MIN_SIZE = 64  # the original returns NaN below 64 px (1/32 grid of 1)
DEFAULT_WEIGHTS = "ps_jax_tiny_synthetic.safetensors"


def pad_amounts(h: int, w: int, multiple: int = 32):
    """The original evaluation's InputPadder ('sintel'): replicate padding to a
    multiple, split evenly with the odd pixel at the bottom/right.
    -> ((top, bottom), (left, right))."""
    ph, pw = (-h) % multiple, (-w) % multiple
    return (ph // 2, ph - ph // 2), (pw // 2, pw - pw // 2)


@functools.partial(jax.jit, static_argnames=("cfg", "iters"))
def _predict(params, left, right, cfg: PromptStereoConfig, iters: int):
    """left/right `[B,H,W,3]` float32 RGB 0..255, H and W multiples of 32 (padded on
    the host, so every raw size that pads to one shape shares this executable) ->
    float32 disparity `[B,H,W]` of the padded images."""
    return forward(params, cfg, left, right, iters)["disp"].astype(jnp.float32)


def pad_images(x: np.ndarray, multiple: int = 32):
    """`[B,H,W,3]` (any real dtype) -> (float32 `[B,H',W',3]` replicate-padded with
    `pad_amounts`, the (row, column) slices that crop the result back to H x W).
    Runs in numpy: padding inside the jitted function would key its cache on the
    raw size, and casting here lets uint8 and float inputs share one executable."""
    h, w = x.shape[1:3]
    (t, b), (l, r) = pad_amounts(h, w, multiple)
    x = np.asarray(x, dtype=np.float32)
    if t or b or l or r:
        x = np.pad(x, ((0, 0), (t, b), (l, r), (0, 0)), mode="edge")
    return x, (slice(t, t + h), slice(l, l + w))


class Model:
    """A loaded PromptStereo: `config`, `params` (plain dict), `trained`, `name`."""

    def __init__(self, params, config: PromptStereoConfig, trained: bool = True, name: str = "promptstereo"):
        self.params = jax.tree_util.tree_map(jnp.asarray, params)
        self.config = config
        self.trained = trained
        self.name = name

    @staticmethod
    def padded_shape(h: int, w: int) -> Tuple[int, int]:
        (t, b), (l, r) = pad_amounts(h, w)
        return h + t + b, w + l + r

    def _check(self, left, right):
        for name, x in (("left", left), ("right", right)):
            if x.ndim not in (3, 4) or x.shape[-1] != 3:
                raise ValueError(f"{name} image must be [H,W,3] or [B,H,W,3] RGB, got shape {tuple(x.shape)}")
            if not (x.dtype == np.uint8 or np.issubdtype(x.dtype, np.floating)):
                raise ValueError(f"{name} image must be uint8 or float (RGB 0..255), got dtype {x.dtype}")
            if np.issubdtype(x.dtype, np.floating) and not np.all(np.isfinite(x)):
                raise ValueError(f"{name} image contains NaN or inf")
        if left.shape != right.shape:
            raise ValueError(f"left and right images differ in shape: {tuple(left.shape)} vs {tuple(right.shape)}")
        h, w = left.shape[-3:-1]
        if h < MIN_SIZE or w < MIN_SIZE:
            raise ValueError(f"images must be at least {MIN_SIZE}x{MIN_SIZE} pixels, got {h}x{w}")

    def predict(self, left, right, iters: int = 32) -> np.ndarray:
        """left/right `[H,W,3]` or `[B,H,W,3]` RGB 0..255 (uint8 or float), any size ->
        float32 disparity `[H,W]` or `[B,H,W]` in pixels (left view)."""
        left, right = np.asarray(left), np.asarray(right)
        self._check(left, right)
        if int(iters) < 1:
            raise ValueError(f"iters must be >= 1, got {iters}")
        single = left.ndim == 3
        if single:
            left, right = left[None], right[None]
        left, crop = pad_images(left)
        right, _ = pad_images(right)
        disp = np.asarray(_predict(self.params, left, right, cfg=self.config, iters=int(iters)))
        disp = np.ascontiguousarray(disp[:, crop[0], crop[1]])
        return disp[0] if single else disp

    __call__ = predict


def _default_weights() -> Optional[Path]:
    try:
        p = resources.files("ps_jax") / "weights" / DEFAULT_WEIGHTS
        return Path(str(p)) if p.is_file() else None
    except (ModuleNotFoundError, FileNotFoundError):  # pragma: no cover
        return None


def load_model(path=None, preset=None, max_disp: Optional[int] = None, dtype: str = "float32",
               seed: int = 0, compilation_cache: Optional[bool] = None) -> Model:
    """Load PromptStereo weights.

    path: an official PromptStereo .safetensors / .pth, a Depth Anything V2 .pth (->
    the original training's initialisation), or a directory written by
    `convert/torch_to_flax.py`. None: the package's default weights (tiny preset);
    if the package has none, a randomly initialised tiny model with `trained=False`.
    preset: a preset name or a config object, for widths whose head count the
    shapes cannot tell. max_disp: the cost-volume range (192, or 576 for the
    '576' checkpoints); it is not stored in torch weights.
    compilation_cache: jax's persistent compilation cache in the user cache folder
    (see `ps_jax.compile_cache`); None follows `PS_JAX_COMPILATION_CACHE` (default
    on), False leaves jax's configuration alone. A folder the user set wins.
    """
    compile_cache.enable_compilation_cache(compilation_cache)
    trained = True
    if path is None:
        path = _default_weights()
        if path is None:
            cfg = get_config(preset or "tiny")
            cfg = cfg.replace(dtype=dtype, **({"max_disp": int(max_disp)} if max_disp else {}))
            return Model(init_params(cfg, jax.random.PRNGKey(seed)), cfg, trained=False, name="untrained-tiny")
    path = Path(path)
    if path.is_dir():
        params, cfg = convert.load_orbax(path)
        if preset is not None:
            cfg = get_config(preset).replace(max_disp=cfg.max_disp)
    else:
        state = convert.read_state_dict(path)
        cfg = convert.infer_config(state, preset, max_disp)
        if convert.is_dav2(state):
            params, trained = convert.init_from_dav2(state, cfg, seed), False
        else:
            params = convert.params_from_state_dict(state, cfg)
    if max_disp is not None:
        cfg = cfg.replace(max_disp=int(max_disp))
    return Model(params, cfg.replace(dtype=dtype), trained=trained, name=path.stem)
