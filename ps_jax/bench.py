"""Benchmark: compile time, steady-state inference, per-iteration cost and memory.

    python -m ps_jax.bench --preset tiny small vitl --size 256x512 --iters 4 8 16 32

One JSON line per case on stdout. Weights are random (timing does not depend on
them). `--hourglass` also times the 3-D hourglass alone against XLA's native 3-D
(transposed) convolutions.
"""
from __future__ import annotations

import argparse
import json
import resource
import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np

from .config import get_config
from .model import forward, init_params


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _time(fn, args, runs):
    jax.block_until_ready(fn(*args))  # warm-up
    ts = []
    for _ in range(runs):
        t = time.perf_counter()
        jax.block_until_ready(fn(*args))
        ts.append(time.perf_counter() - t)
    return statistics.median(ts)


def bench_case(preset, h, w, iters, dtype, runs, params_cache):
    cfg = get_config(preset).replace(dtype=dtype)
    key = (preset, dtype)
    if key not in params_cache:
        params_cache.clear()
        params_cache[key] = init_params(get_config(preset), jax.random.PRNGKey(0))
    params = params_cache[key]
    rng = np.random.default_rng(0)
    left = jnp.asarray(rng.uniform(0, 255, (1, h, w, 3)).astype(np.float32))
    right = jnp.roll(left, -8, axis=2)
    fn = jax.jit(lambda p, l, r: forward(p, cfg, l, r, iters)["disp"])
    t0 = time.perf_counter()
    compiled = fn.lower(params, left, right).compile()
    compile_s = time.perf_counter() - t0
    mem = compiled.memory_analysis()
    temp_mb = getattr(mem, "temp_size_in_bytes", 0) / 2 ** 20 if mem is not None else None
    sec = _time(compiled, (params, left, right), runs)
    return dict(preset=preset, size=f"{h}x{w}", iters=iters, dtype=dtype, compile_s=round(compile_s, 2),
                seconds=round(sec, 4), xla_temp_mb=None if temp_mb is None else round(temp_mb, 1),
                peak_rss_mb=round(_rss_mb(), 1), device=jax.devices()[0].device_kind)


def bench_hourglass(preset, h, w, runs):
    """Our hourglass (depth-folded 3-D convs, sub-pixel transposed convs) vs XLA's
    native conv3d / conv_transpose on the same weights."""
    from . import ops
    from .cost_volume import Hourglass
    cfg = get_config(preset)
    g, d = cfg.gwc_group, cfg.num_disp
    hh, ww = h // 4, w // 4
    rng = np.random.default_rng(0)
    vol = jnp.asarray(rng.standard_normal((1, d, hh, ww, g)).astype(np.float32))
    feats = [jnp.asarray(rng.standard_normal((1, hh >> i, ww >> i, c)).astype(np.float32))
             for i, c in enumerate(cfg.feat_dim)]
    hg = Hourglass(g)
    p = hg.init(jax.random.PRNGKey(0), vol, feats)
    ours = jax.jit(lambda p, v, f: hg.apply(p, v, f))
    out = {"preset": preset, "size": f"{h}x{w}", "part": "hourglass", "ours_s": round(_time(ours, (p, vol, feats), runs), 4)}

    def native_conv3d(x, k, stride=1, padding=0):
        return jax.lax.conv_general_dilated(x, k.astype(x.dtype), (stride,) * 3, [(padding, padding)] * 3,
                                            dimension_numbers=("NDHWC", "DHWIO", "NDHWC"))

    def native_convt3d(x, k):
        return jax.lax.conv_transpose(x, jnp.swapaxes(k, -1, -2), (2, 2, 2), [(2, 2)] * 3,
                                      dimension_numbers=("NDHWC", "DHWIO", "NDHWC"), transpose_kernel=True)

    orig = ops.conv3d, ops.conv_transpose3d_k4s2p1
    ops.conv3d, ops.conv_transpose3d_k4s2p1 = native_conv3d, native_convt3d
    try:
        native = jax.jit(lambda p, v, f: hg.apply(p, v, f))
        ref = native(p, vol, feats)
        out["native_s"] = round(_time(native, (p, vol, feats), runs), 4)
        out["max_abs_diff"] = float(jnp.abs(ref - ours(p, vol, feats)).max())
    finally:
        ops.conv3d, ops.conv_transpose3d_k4s2p1 = orig
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", nargs="+", default=["tiny", "small", "vitl"])
    ap.add_argument("--size", nargs="+", default=["256x512"])
    ap.add_argument("--iters", nargs="+", type=int, default=[4, 8, 16, 32])
    ap.add_argument("--dtype", nargs="+", default=["float32"])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--hourglass", action="store_true")
    args = ap.parse_args(argv)
    cache = {}
    for preset in args.preset:
        for size in args.size:
            h, w = (int(v) for v in size.lower().split("x"))
            if args.hourglass:
                print(json.dumps(bench_hourglass(preset, h, w, args.runs)), flush=True)
            rows = []
            for dtype in args.dtype:
                for it in args.iters:
                    r = bench_case(preset, h, w, it, dtype, args.runs, cache)
                    rows.append(r)
                    print(json.dumps(r), flush=True)
                if len(rows) >= 2:  # linear fit: fixed cost + per-iteration cost
                    x = np.array([r["iters"] for r in rows if r["dtype"] == dtype], float)
                    y = np.array([r["seconds"] for r in rows if r["dtype"] == dtype], float)
                    slope, icpt = np.polyfit(x, y, 1)
                    print(json.dumps(dict(preset=preset, size=size, dtype=dtype, fit="seconds = fixed + per_iter * iters",
                                          fixed_s=round(icpt, 4), per_iter_s=round(slope, 4))), flush=True)
                rows = []


if __name__ == "__main__":
    main()
