"""Memory and time of one training step under remat / stop_disp_grad.

``python -m train.bench --preset tiny --size 128 256 --batch 4 --iters 12 [--time 5]``

For each of remat off/on x stop_disp_grad on/off it compiles the step for the
default backend and prints XLA's own buffer assignment (``memory_analysis()``:
arguments, temporaries, outputs; what the device must hold at the peak), which
does not depend on machine load. ``--time N`` also runs N steps on random inputs
and reports the median seconds per step. ``--unroll`` picks how the iterations are
compiled (default: as the training step does on this backend). One JSON line per
case; ``--out FILE`` appends them there.
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import jax
import jax.numpy as jnp
import numpy as np

from ps_jax.config import get_config, resolve_unroll
from ps_jax.convert import reference_shapes
from train.step import ORIGINAL_FREEZE, StepConfig, init_state, make_step

__all__ = ["measure", "main"]


def _batch(b, h, w, abstract):
    if abstract:
        img = jax.ShapeDtypeStruct((b, h, w, 3), jnp.float32)
        m = jax.ShapeDtypeStruct((b, h, w), jnp.float32)
        return {"left": img, "right": img, "disp": m, "valid": m}
    rng = np.random.default_rng(0)
    left = rng.uniform(0, 255, (b, h, w, 3)).astype(np.float32)
    return {"left": left, "right": np.roll(left, -8, axis=2), "disp": np.full((b, h, w), 8.0, np.float32),
            "valid": np.ones((b, h, w), np.float32)}


def measure(preset, size, batch, iters, remat, stop_disp_grad, dtype="float32", unroll=None, steps=0,
            freeze=ORIGINAL_FREEZE):
    """One case -> dict of bytes (XLA buffer assignment) and, with steps > 0, s/step."""
    cfg = get_config(preset).replace(dtype=dtype, remat=remat)
    sc = StepConfig(iters=iters, stop_disp_grad=stop_disp_grad, freeze=tuple(freeze), unroll=unroll)
    h, w = size
    step = jax.jit(make_step(cfg, sc), donate_argnums=0)
    if steps:
        from ps_jax.model import init_params

        params = init_params(cfg, 0)
        state, const = init_state(params, cfg, sc)
    else:  # shapes only: nothing is allocated or computed
        state, const = jax.eval_shape(lambda p: init_state(p, cfg, sc), reference_shapes(cfg))
    b = _batch(batch, h, w, abstract=not steps)
    t0 = time.perf_counter()
    compiled = step.lower(state, const, b).compile()
    compile_s = time.perf_counter() - t0
    mem = compiled.memory_analysis()
    rec = {"preset": preset, "size": [h, w], "batch": batch, "iters": iters, "dtype": dtype, "remat": remat,
           "stop_disp_grad": stop_disp_grad, "unroll": resolve_unroll(unroll),
           "backend": jax.default_backend(), "device": jax.devices()[0].device_kind,
           "argument_bytes": int(mem.argument_size_in_bytes), "output_bytes": int(mem.output_size_in_bytes),
           "temp_bytes": int(mem.temp_size_in_bytes), "alias_bytes": int(mem.alias_size_in_bytes),
           "compile_s": round(compile_s, 1)}
    rec["peak_gib"] = round((rec["argument_bytes"] + rec["output_bytes"] + rec["temp_bytes"] - rec["alias_bytes"])
                            / 2**30, 3)
    if steps:
        times = []
        for _ in range(steps + 1):
            t = time.perf_counter()
            state, m = compiled(state, const, b)
            jax.block_until_ready(m["loss"])
            times.append(time.perf_counter() - t)
        rec["s_per_step"] = round(float(np.median(times[1:])), 3)
    return rec


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--preset", default="tiny")
    ap.add_argument("--size", type=int, nargs=2, default=(128, 256), metavar=("H", "W"),
                    help="input height and width (default 128 256)")
    ap.add_argument("--batch", type=int, default=4, help="per device")
    ap.add_argument("--iters", type=int, default=12)
    ap.add_argument("--dtype", default="float32", choices=("float32", "bfloat16"))
    ap.add_argument("--unroll", choices=("auto", "yes", "no"), default="auto")
    ap.add_argument("--time", type=int, default=0, metavar="N", help="also time N steps")
    ap.add_argument("--cases", default="off/stop,on/stop,off/through,on/through",
                    help="remat(on|off)/disparity gradient(stop|through), comma separated")
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    unroll = {"auto": None, "yes": True, "no": False}[a.unroll]
    for case in a.cases.split(","):
        rm, sd = case.split("/")
        rec = measure(a.preset, tuple(a.size), a.batch, a.iters, rm == "on", sd == "stop", a.dtype, unroll, a.time)
        rec["host"] = f"{platform.machine()} {jax.local_device_count()} device(s)"
        line = json.dumps(rec)
        print(line, flush=True)
        if a.out:
            with open(a.out, "a") as f:
                f.write(line + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
