"""Public surface: `load_model(...)` and `Model.predict(left, right)`."""
from __future__ import annotations

import functools
from importlib import resources
from pathlib import Path
from typing import Optional, Tuple

import jax
import jax.numpy as jnp
import numpy as np

from . import convert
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


@functools.partial(jax.jit, static_argnames=("cfg", "iters", "tol"))
def _predict(params, left, right, cfg: PromptStereoConfig, iters: int, tol=None):
    h, w = left.shape[1:3]
    (t, b), (l, r) = pad_amounts(h, w)
    pad = ((0, 0), (t, b), (l, r), (0, 0))
    left = jnp.pad(left.astype(jnp.float32), pad, mode="edge")
    right = jnp.pad(right.astype(jnp.float32), pad, mode="edge")
    out = forward(params, cfg, left, right, iters, tol=tol)
    used = out.get("iters_used", jnp.full((left.shape[0],), iters, jnp.int32))
    return out["disp"][:, t:t + h, l:l + w].astype(jnp.float32), used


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

    def predict(self, left, right, iters: int = 32, tol: Optional[float] = None):
        """left/right `[H,W,3]` or `[B,H,W,3]` RGB 0..255 (uint8 or float), any size ->
        float32 disparity `[H,W]` or `[B,H,W]` in pixels (left view).

        tol: adaptive iterations: each image stops once its mean |update| falls below
        `tol` full-resolution pixels (at most `iters`); then the result is
        (disparity, iterations used per image `[B]` int32, or an int for one image)."""
        left, right = np.asarray(left), np.asarray(right)
        self._check(left, right)
        if int(iters) < 1:
            raise ValueError(f"iters must be >= 1, got {iters}")
        single = left.ndim == 3
        if single:
            left, right = left[None], right[None]
        if tol is not None and not float(tol) >= 0:
            raise ValueError(f"tol must be a number >= 0 (full-res px), got {tol}")
        disp, used = _predict(self.params, left, right, cfg=self.config, iters=int(iters),
                              tol=None if tol is None else float(tol))
        disp, used = np.asarray(disp), np.asarray(used)
        if single:
            disp, used = disp[0], int(used[0])
        return disp if tol is None else (disp, used)

    __call__ = predict


def _default_weights() -> Optional[Path]:
    try:
        p = resources.files("ps_jax") / "weights" / DEFAULT_WEIGHTS
        return Path(str(p)) if p.is_file() else None
    except (ModuleNotFoundError, FileNotFoundError):  # pragma: no cover
        return None


def load_model(path=None, preset=None, max_disp: Optional[int] = None, dtype: str = "float32",
               seed: int = 0) -> Model:
    """Load PromptStereo weights.

    path: an official PromptStereo .safetensors / .pth, a Depth Anything V2 .pth (->
    the original training's initialisation), or a directory written by
    `convert/torch_to_flax.py`. None: the package's default weights (tiny preset);
    if the package has none, a randomly initialised tiny model with `trained=False`.
    preset: a preset name or a config object, for widths whose head count the
    shapes cannot tell. max_disp: the cost-volume range (192, or 576 for the
    '576' checkpoints); it is not stored in torch weights.
    """
    trained = True
    if path is None:
        path = _default_weights()
        if path is None:
            cfg = get_config(preset or "tiny")
            cfg = cfg.replace(dtype=dtype, **({"max_disp": int(max_disp)} if max_disp else {}))
            return Model(init_params(cfg, jax.random.PRNGKey(seed)), cfg, trained=False, name="untrained-tiny")
    path = Path(path)
    if path.is_dir():
        params, cfg = convert.load_orbax(path, preset)
        if preset is not None:
            cfg = get_config(preset).replace(max_disp=cfg.max_disp)
    else:
        state = convert.read_state_dict(path)
        stored = None if convert.is_dav2(state) else convert.stored_config(path)
        if stored is not None:  # a ps-jax export: its own config, checked against the request
            if preset is not None:
                convert.check_variant(stored.variant(), get_config(preset), path)
            cfg = stored
        else:
            cfg = convert.infer_config(state, preset, max_disp)
        if convert.is_dav2(state):
            params, trained = convert.init_from_dav2(state, cfg, seed), False
        else:
            params = convert.params_from_state_dict(state, cfg)
    if max_disp is not None:
        cfg = cfg.replace(max_disp=int(max_disp))
    return Model(params, cfg.replace(dtype=dtype), trained=trained, name=path.stem)
