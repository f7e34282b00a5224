"""ps-jax: PromptStereo (zero-shot stereo matching) in JAX/Flax."""
from .api import Model, load_model, pad_amounts
from .evaluation import evaluate
from .export import load_exported, save_exported
from .config import PRESETS, PromptStereoConfig, ViTConfig, get_config
from .model import forward, init_params

__all__ = ["Model", "load_model", "pad_amounts", "PRESETS", "PromptStereoConfig", "ViTConfig",
           "get_config", "forward", "init_params", "load_exported", "save_exported", "evaluate"]
__version__ = "0.1.0"
