"""Run the ps-jax command line with a stand-in model, for subprocess tests.

    python tests/standin_cli.py infer ...

The model is a constant prediction configured by the JSON in $PS_JAX_STANDIN:
``value`` (px), ``max_disp``, ``nan_if_red`` (pairs whose left image has this
red value at pixel (0, 0) predict NaN there), ``memory_per_pixel`` (a memory
estimate in bytes per pixel, checked against ``max_memory`` like Model.check_memory). Every load and predict call is
appended to the file $PS_JAX_STANDIN_LOG, so a test can prove the model was
never loaded.
"""
import json
import os
import sys
from types import SimpleNamespace

import numpy as np

import ps_jax
from ps_jax import cli


class StandIn:
    name = "standin"
    trained = False

    def __init__(self, spec, input_scale=None):
        self.spec = spec
        self.config = SimpleNamespace(max_disp=spec.get("max_disp", 192))
        self.input_scale = 1.0 if input_scale is None else input_scale

    def padded_shape(self, h, w):
        return -(-h // 32) * 32, -(-w // 32) * 32

    def check_memory(self, h, w, batch=1, max_memory=None):
        need = self.spec.get("memory_per_pixel", 0) * h * w * batch
        if max_memory is not None and need > max_memory:
            raise ValueError(f"a {w}x{h} pair needs about {need} bytes, over {max_memory}")
        return need

    def predict(self, left, right, iters=32, **options):
        _log("predict", list(left.shape))
        disp = np.full(left.shape[:2], self.spec.get("value", 5.0), np.float32)
        if "nan_if_red" in self.spec and int(left[0, 0, 0]) == self.spec["nan_if_red"]:
            disp[0, 0] = np.nan
        return disp


def _log(*what):
    with open(os.environ["PS_JAX_STANDIN_LOG"], "a") as f:
        f.write(json.dumps(what) + "\n")


def load_model(path=None, preset=None, max_disp=None, dtype="float32", input_scale=None):
    _log("load", path)
    return StandIn(json.loads(os.environ.get("PS_JAX_STANDIN", "{}")), input_scale)


if __name__ == "__main__":
    ps_jax.load_model = load_model
    sys.exit(cli.main(sys.argv[1:]))
