"""Public surface: `load_model(...)` and `Model.predict(left, right)`."""
from __future__ import annotations

import functools
import warnings
from importlib import resources
from pathlib import Path
from typing import Optional, Tuple

import jax
import jax.numpy as jnp
import numpy as np

from . import compile_cache, convert, input_scale as scaling, memory, trace_cache
from .config import PromptStereoConfig, get_config

MIN_SIZE = 64  # the original returns NaN below 64 px (1/32 grid of 1)
DEFAULT_WEIGHTS = "ps_jax_tiny_wider.safetensors"
# The default weights run on the pair enlarged 1.25x: on held-out synthetic pairs (112,
# five seeds) EPE 0.96 px / Bad-2 5.3 % against 1.16 / 6.6 at 1x and 0.99 / 5.8 at 1.5x;
# on 240 pairs 1.375x ties (1.03 / 5.42 against 1.04 / 5.50) at 1.21x the pixels
DEFAULT_WEIGHTS_INPUT_SCALE = 1.25
# Their cost-volume range in the network's pixels: 160 at 1.25x, the range they were
# last trained with (train/configs/tiny_wide_big.py), 128 px of the input
DEFAULT_WEIGHTS_MAX_DISP = 160
# ... and their disparity is polished at full resolution (`ps_jax.polish`, PolishConfig()):
# on the 376 held-out dense pairs of `python -m train.heldout --dense` EPE 1.78 -> 1.72 px,
# Bad-2 9.48 -> 9.09 %, every one of the seven sets better on both
DEFAULT_WEIGHTS_POLISH = True
# ... at 16 iterations, what they were chosen at (`train.heldout`'s default); a
# checkpoint given by path runs the original's 32
DEFAULT_WEIGHTS_ITERS = 16
DEFAULT_ITERS = 32


def pad_amounts(h: int, w: int, multiple: int = 32):
    """The original evaluation's InputPadder ('sintel'): replicate padding to a
    multiple, split evenly with the odd pixel at the bottom/right.
    -> ((top, bottom), (left, right))."""
    ph, pw = (-h) % multiple, (-w) % multiple
    return (ph // 2, ph - ph // 2), (pw // 2, pw - pw // 2)


def _predict_fn(params, left, right, iters, tol, cfg: PromptStereoConfig, vit_out=None):
    """left/right `[B,H,W,3]` float32 RGB 0..255, H and W multiples of 32 (padded on
    the host, so every raw size that pads to one shape shares this executable);
    iters int32 and tol float32 are traced (a new count or tolerance does not
    recompile; tol < 0 never stops early) -> (float32 disparity `[B,H,W]` of the
    padded images, iterations used `[B]`). `vit_out`: DINOv2's output from
    `_backbone_fn`, where the backbone runs as a program of its own."""
    from .model import forward  # here, not at the top: a cached program runs without Flax

    out = forward(params, cfg, left, right, iters, tol=tol, vit_out=vit_out)
    return out["disp"].astype(jnp.float32), out["iters_used"]


def _backbone_fn(params, left, right, cfg: PromptStereoConfig):
    """DINOv2 on the pair (`model.encode_vit`) -> (maps, cls) for `_predict_fn`."""
    from .model import encode_vit

    return encode_vit(params, cfg, left, right)


_predict = jax.jit(_predict_fn, static_argnames=("cfg",))


@functools.partial(jax.jit, static_argnames=("cfg",))
def _polish(left, right, disp, cfg):
    from .polish import polish

    return polish(left, right, disp, cfg)[0]


def as_polish(polish):
    """``load_model``'s ``polish`` -> a `ps_jax.polish.PolishConfig` or None (off):
    True is the default `PolishConfig()`, False or None off, a PolishConfig itself."""
    from .polish import PolishConfig

    if polish is True:
        return PolishConfig()
    if polish is None or polish is False:
        return None
    if isinstance(polish, PolishConfig):
        return polish
    raise ValueError(f"polish must be True, False, None or a ps_jax.polish.PolishConfig, got {polish!r}")


@functools.lru_cache(maxsize=None)
def _jitted(fn, options: tuple):
    """`fn` jitted with XLA options ((name, value), ...); () is `_predict` for `_predict_fn`."""
    if not options and fn is _predict_fn:
        return _predict
    return jax.jit(fn, static_argnames=("cfg",), compiler_options=dict(options) or None)


def predict_jit(cfg: PromptStereoConfig):
    """The jitted `_predict` that `cfg` runs with (`xla_options.compiler_options`)."""
    from . import xla_options

    return _jitted(_predict_fn, xla_options.compiler_options(cfg))


def backbone_jit(cfg: PromptStereoConfig):
    """The jitted `_backbone_fn` where `cfg`'s DINOv2 compiles as a program of its own
    (`xla_options.backbone_options`), else None."""
    from . import xla_options

    options = xla_options.backbone_options(cfg)
    return None if options is None else _jitted(_backbone_fn, options)


def jitted_predict(cfg: PromptStereoConfig):
    """`(params, left, right, iters, tol) -> (disp, iters used)` for `cfg` with the
    library's programs: `predict_jit`, after `backbone_jit` where that is one of its own."""
    rest, backbone = predict_jit(cfg), backbone_jit(cfg)
    if backbone is None:
        return functools.partial(rest, cfg=cfg)

    def run(params, left, right, iters, tol):
        return rest(params, left, right, iters, tol, cfg=cfg, vit_out=backbone(params, left, right, cfg=cfg))

    return run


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
    """A loaded PromptStereo: `config`, `params` (plain dict), `trained`, `name`, and
    `input_scale`: the factor the pair is resized by before the network (1: as given;
    the disparity always comes back in the input's pixels, `ps_jax.input_scale`), and
    `polish`: the `ps_jax.polish.PolishConfig` its disparity is polished with at the
    input's resolution, or None (as the network gives it); `iters`: the refinement
    iterations `predict` runs when not told."""

    def __init__(self, params, config: PromptStereoConfig, trained: bool = True, name: str = "promptstereo",
                 input_scale: float = 1.0, polish=None, iters: int = DEFAULT_ITERS):
        # `convert.DeferredParams`: checked weights converted on first use of `params`
        self._deferred = params if isinstance(params, convert.DeferredParams) else None
        self._params = None if self._deferred is not None else jax.tree_util.tree_map(jnp.asarray, params)
        self.config = config
        self.trained = trained
        self.name = name
        self.input_scale = scaling.check_scale(input_scale)
        self.polish = as_polish(polish)
        if int(iters) < 1:
            raise ValueError(f"iters must be >= 1, got {iters}")
        self.iters = int(iters)

    @property
    def params(self):
        """The param tree (device arrays); weights `load_model` checked are converted here
        the first time, after `predict` has compiled its first program."""
        if self._params is None:
            self._params = jax.tree_util.tree_map(jnp.asarray, self._deferred.load())
            self._deferred = None
        return self._params

    @params.setter
    def params(self, value):
        self._params, self._deferred = jax.tree_util.tree_map(jnp.asarray, value), None

    def param_shapes(self):
        """The param tree's shapes and dtypes (arrays, or ShapeDtypeStructs while the
        weights wait to be converted): nothing is loaded."""
        return self._deferred.shapes if self._params is None else self._params

    def network_size(self, h: int, w: int) -> Tuple[int, int]:
        """The size the network sees for an `h x w` input (before padding)."""
        return scaling.scaled_size(h, w, self.input_scale) if self.input_scale != 1 else (h, w)

    def padded_shape(self, h: int, w: int) -> Tuple[int, int]:
        """The padded network size for an `h x w` input: one compile per such shape."""
        h, w = self.network_size(h, w)
        (t, b), (l, r) = pad_amounts(h, w)
        return h + t + b, w + l + r

    @staticmethod
    def _as_input(x, name: str, strict_range: bool) -> np.ndarray:
        """One image or batch -> uint8 or native-endian float32, checked."""
        x = np.asarray(x)
        if x.ndim not in (3, 4) or x.shape[-1] != 3:
            raise ValueError(f"{name} image must be [H,W,3] or [B,H,W,3] RGB, got shape {tuple(x.shape)}")
        if x.ndim == 4 and x.shape[0] == 0:
            raise ValueError(f"{name} batch is empty (shape {tuple(x.shape)}): give at least one image")
        if x.dtype == np.uint8:
            return x
        if not np.issubdtype(x.dtype, np.floating):
            raise ValueError(f"{name} image must be uint8 or float (RGB 0..255), got dtype {x.dtype}")
        was_finite = bool(np.all(np.isfinite(x)))
        # native byte order first: a '>f4' array handed to XLA as is is read byte-swapped
        with np.errstate(over="ignore"):
            x = x.astype(np.float32)
        if not was_finite:
            raise ValueError(f"{name} image contains NaN or inf")
        if not np.all(np.isfinite(x)):
            raise ValueError(f"{name} image has values beyond the float32 range (|x| > 3.4e38), "
                             "which become inf in float32; give RGB 0..255")
        if x.size and float(x.max()) <= 1.0:
            msg = (f"{name} image is float with values in {float(x.min()):g}..{float(x.max()):g}: "
                   "predict expects RGB 0..255 (multiply 0..1 images by 255)")
            if strict_range:
                raise ValueError(msg)
            warnings.warn(msg, UserWarning, stacklevel=4)
        return x

    def _check(self, left, right, strict_range: bool = False):
        """Validated ``(left, right)``: uint8 or native float32, ``[H,W,3]`` / ``[B,H,W,3]``."""
        left = self._as_input(left, "left", strict_range)
        right = self._as_input(right, "right", strict_range)
        if left.shape != right.shape:
            raise ValueError(f"left and right images differ in shape: {tuple(left.shape)} vs {tuple(right.shape)}")
        h, w = left.shape[-3:-1]
        if h < MIN_SIZE or w < MIN_SIZE:
            raise ValueError(f"images must be at least {MIN_SIZE}x{MIN_SIZE} pixels, got {h}x{w}")
        return left, right

    def param_bytes(self) -> int:
        return int(sum(np.dtype(x.dtype).itemsize * int(np.prod(x.shape))
                       for x in jax.tree_util.tree_leaves(self.param_shapes())))

    def check_memory(self, height: int, width: int, batch: int = 1, max_memory: Optional[int] = None) -> int:
        """Estimated bytes of a call at this size; raises `memory.MemoryLimitError` (a
        ValueError) above ``max_memory`` (None: the machine's available memory)."""
        return memory.check_memory(self.config, batch, height, width, self.padded_shape(height, width),
                                   self.param_bytes(), max_memory, self.input_scale)

    def predict(self, left, right, iters: Optional[int] = None, tol: Optional[float] = None, strict_range: bool = False,
                max_memory: Optional[int] = None):
        """left/right `[H,W,3]` or `[B,H,W,3]` RGB 0..255 (uint8 or float), any size ->
        float32 disparity `[H,W]` or `[B,H,W]` in pixels (left view).

        iters: refinement iterations (None: `Model.iters`).
        tol: adaptive iterations: each image stops once its mean |update| falls below
        `tol` full-resolution pixels (at most `iters`); then the result is
        (disparity, iterations used per image `[B]` int32, or an int for one image).
        Float images are converted to native float32 first and checked after the
        cast. A float image whose maximum is <= 1 (a 0..1 image) gives a warning, or
        a ValueError with ``strict_range=True``. A size whose estimated memory
        (`ps_jax.memory.estimate_bytes`) exceeds ``max_memory`` bytes (None: the
        machine's available memory) raises `memory.MemoryLimitError`. With
        `input_scale` != 1 the network runs on the resized pair and its disparity is
        resized back to `[H,W]` and expressed in the input's pixels; with `polish` set,
        it is then polished against the pair as given (`ps_jax.polish`)."""
        left, right = self._check(left, right, strict_range)
        iters = self.iters if iters is None else iters
        if int(iters) < 1:
            raise ValueError(f"iters must be >= 1, got {iters}")
        single = left.ndim == 3
        if single:
            left, right = left[None], right[None]
        if tol is not None and not float(tol) >= 0:
            raise ValueError(f"tol must be a number >= 0 (full-res px), got {tol}")
        h, w = left.shape[1:3]
        sh, sw = self.network_size(h, w)
        if min(sh, sw) < MIN_SIZE:
            raise ValueError(f"at input_scale {self.input_scale:g} a {h}x{w} pair becomes {sh}x{sw}, below the "
                             f"{MIN_SIZE}x{MIN_SIZE} pixels the network needs")
        self.check_memory(h, w, left.shape[0], max_memory)
        given = (left, right)
        if (sh, sw) != (h, w):
            left, right = (scaling.resize_images_host(x, sh, sw) for x in (left, right))
        left, crop = pad_images(left)
        right, _ = pad_images(right)
        # compiled (or read from the caches) before the weights take their memory
        program = trace_cache.predict_program(self.config, self.param_shapes(), left)
        # tol is in the input's pixels; the network's updates are in its own
        tol = -1.0 if tol is None else float(tol) * sw / w
        disp, used = program(self.params, left, right, np.int32(iters), np.float32(tol))
        disp = np.asarray(disp)[:, crop[0], crop[1]]
        if (sh, sw) != (h, w):
            disp = scaling.disparity_to_input_host(disp, h, w)
        if self.polish is not None:
            # float32 on the host: uint8 and float pairs share one program
            disp = _polish(*(np.asarray(x, np.float32) for x in given), np.asarray(disp, np.float32), cfg=self.polish)
        disp = np.ascontiguousarray(np.asarray(disp))
        used = np.asarray(used)
        if single:
            disp, used = disp[0], int(used[0])
        return disp if tol < 0 else (disp, used)

    __call__ = predict


def _default_weights() -> Optional[Path]:
    try:
        p = resources.files("ps_jax") / "weights" / DEFAULT_WEIGHTS
        return Path(str(p)) if p.is_file() else None
    except (ModuleNotFoundError, FileNotFoundError):  # pragma: no cover
        return None


def load_model(path=None, preset=None, max_disp: Optional[int] = None, dtype: str = "float32",
               seed: int = 0, compilation_cache: Optional[bool] = None,
               input_scale: Optional[float] = None, polish=None) -> Model:
    """Load PromptStereo weights.

    path: an official PromptStereo .safetensors / .pth, a Depth Anything V2 .pth (->
    the original training's initialisation), or a directory written by
    `convert/torch_to_flax.py`. None: the package's default weights (tiny-wide preset,
    max_disp `DEFAULT_WEIGHTS_MAX_DISP` and input_scale `DEFAULT_WEIGHTS_INPUT_SCALE`
    unless given); if the package has none, a randomly initialised tiny model with
    `trained=False`.
    preset: a preset name or a config object, for widths whose head count the
    shapes cannot tell. max_disp: the cost-volume range (192, or 576 for the
    '576' checkpoints); it is not stored in torch weights. It is the network's range,
    in the pixels of the pair it sees (the input times input_scale).
    input_scale: resize the pair by this factor before the network (`Model.input_scale`;
    default 1 for a checkpoint given by path).
    polish: polish the disparity at the input's resolution (`Model.polish`, `ps_jax.polish`):
    True (`PolishConfig()`), False, or a `PolishConfig`; None: on for the package's
    default weights (`DEFAULT_WEIGHTS_POLISH`), off for a checkpoint given by path.
    The model's `iters` (what `predict` runs when not told): 16 for the package's default
    weights (`DEFAULT_WEIGHTS_ITERS`), the original's 32 otherwise.
    A .safetensors is checked at once (every tensor for NaN/inf, every key and shape
    against the model) and its tensors are converted into the model's arrays on first
    use, after `predict` has its first program, so that compiling and the weights do not
    take their memory at the same time; a file changed on disk in between is refused.
    compilation_cache: jax's persistent compilation cache in the user cache folder
    (see `ps_jax.compile_cache`); None follows `PS_JAX_COMPILATION_CACHE` (default
    on), False leaves jax's configuration alone. A folder the user set wins.
    """
    if input_scale is not None:
        scaling.check_scale(input_scale)  # before any loading: a bad value fails at once
    as_polish(polish)  # likewise
    compile_cache.enable_compilation_cache(compilation_cache)
    if path is None:
        if max_disp is None:
            max_disp = DEFAULT_WEIGHTS_MAX_DISP
        path = _default_weights()
        if path is None:
            cfg = get_config(preset or "tiny")
            cfg = cfg.replace(dtype=dtype, **({"max_disp": int(max_disp)} if max_disp else {}))
            from .model import init_params

            return Model(init_params(cfg, jax.random.PRNGKey(seed)), cfg, trained=False, name="untrained-tiny",
                         input_scale=1.0 if input_scale is None else input_scale, polish=polish)
        if input_scale is None:
            input_scale = DEFAULT_WEIGHTS_INPUT_SCALE
        if polish is None:
            polish = DEFAULT_WEIGHTS_POLISH
        iters = DEFAULT_WEIGHTS_ITERS
    else:
        iters = DEFAULT_ITERS
    path = Path(path)
    params, cfg, kind = convert.load_params(path, preset, max_disp, seed, defer=True)
    return Model(params, cfg.replace(dtype=dtype), trained=kind != "dav2", name=path.stem,
                 input_scale=1.0 if input_scale is None else input_scale, polish=polish, iters=iters)
