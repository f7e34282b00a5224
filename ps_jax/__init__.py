"""ps-jax: PromptStereo (zero-shot stereo matching) in JAX/Flax."""
from .api import Model, load_model, pad_amounts
from .evaluation import evaluate
from .export import load_exported, save_exported
from .config import PRESETS, PromptStereoConfig, ViTConfig, get_config
from .polish import PolishConfig

__all__ = ["Model", "load_model", "pad_amounts", "PRESETS", "PromptStereoConfig", "ViTConfig",
           "get_config", "PolishConfig", "forward", "init_params", "load_exported", "save_exported", "evaluate"]
__version__ = "0.1.0"


def __getattr__(name):
    # The Flax model is imported on first use: loading weights and running a cached
    # program (ps_jax.trace_cache) need neither Flax nor the modules' code.
    if name in ("forward", "init_params"):
        from . import model
        return getattr(model, name)
    raise AttributeError(f"module 'ps_jax' has no attribute {name!r}")
