"""Benchmark: compile time, steady-state inference, per-iteration cost, FLOPs and memory.

    python -m ps_jax.bench --preset tiny small vitl --size 256 512 --size 384 768 --iters 4 8 16 32

One JSON line per case on stdout, then a linear fit per preset, size and dtype
(fixed seconds + seconds per iteration) with the GFLOP of the fixed part and of one
iteration from XLA's cost analysis and the GFLOP/s each part reaches, next to this
machine's measured matmul peak (float32 and bfloat16 x bfloat16 -> float32),
so the distance to the roofline shows (the GFLOP are the model's, counted with direct
convolutions; where Winograd's products stand in, GFLOP/s is the effective rate).
Each case compiles as `predict` does: the library's XLA options (`--xla-options xla`:
XLA's defaults), DINOv2 as a program of its own where `xla_options.backbone_options`
says so, the library's 3x3 convolutions (`--convolutions xla`: XLA's everywhere).
Weights are random (timing does not depend on them); the persistent compilation
cache is not used (compile_s is a real compile).
`--hourglass` also times the 3-D hourglass alone with its 3-D (transposed)
convolutions on XLA's native ops instead of the depth-folded ones.
"""
from __future__ import annotations

import argparse
import contextlib
import json
import os
import resource
import statistics
import time
from typing import Dict

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from . import torch_layout as ck
from . import convert, winograd, xla_options
from .config import PromptStereoConfig, get_config
from .model import encode_vit, forward

OPS3D = ("folded", "native")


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


def random_params(cfg: PromptStereoConfig, seed: int = 0):
    """Random weights for timing, without a Flax init (minutes on a CPU): torch's
    default init where `convert.torch_default_init` knows it, N(0, 0.02) for the
    rest (position / class tokens, LayerScale)."""
    shapes = convert.torch_shapes(cfg)
    rng = np.random.default_rng(seed)
    state = {}
    for k, s in shapes.items():
        try:
            state.update(convert.torch_default_init(shapes, [k], seed))
        except KeyError:
            state[k] = rng.normal(0.0, 0.02, s).astype(np.float32)
    return ck.state_dict_to_params(state, convert.reference_shapes(cfg))


def _flops(cost) -> float:
    if isinstance(cost, (list, tuple)):  # older jax: one dict per computation
        cost = cost[0] if cost else {}
    return float((cost or {}).get("flops", 0.0))


def flop_accounting(params, cfg: PromptStereoConfig, h: int, w: int, batch: int = 1) -> Dict[str, float]:
    """GFLOP of the fixed part (everything but the iterations) and of one iteration
    at a padded size, from XLA's cost analysis of the lowered programs (no compile).

    XLA counts a while-loop body once whatever its trip count, so both programs are the
    iterations unrolled: one iteration is the 2-iteration program minus the 1-iteration
    one, and the fixed part the rest of the latter (the recurrent unit's once-per-pair
    context included, which a 0-iteration program would drop as unused).
    Counted with XLA's direct convolutions: the model's FLOPs, of which Winograd's
    products (`ps_jax.winograd`) compute a 3x3 convolution's share in 16/36 of them.
    """
    x = jax.ShapeDtypeStruct((batch, h, w, 3), jnp.float32)
    ucfg = cfg.replace(unroll=True)

    def gflop(iters):
        fn = jax.jit(lambda p, l, r: forward(p, ucfg, l, r, iters)["disp"])
        with _convolutions("xla"):  # the model's FLOPs: Winograd's blocks are a loop XLA counts once
            return _flops(fn.lower(params, x, x).cost_analysis()) / 1e9

    one, two = gflop(1), gflop(2)
    return dict(fixed_gflop=one - (two - one), per_iter_gflop=two - one)


def matmul_peak(dtype: str = "float32", n: int = 2048, runs: int = 5) -> float:
    """GFLOP/s of an n x n matmul on this machine, accumulating in float32
    (bfloat16: bf16 x bf16 -> f32, the mixed-precision kernels)."""
    rng = np.random.default_rng(0)
    a = jnp.asarray(rng.standard_normal((n, n)), jnp.dtype(dtype))
    b = jnp.asarray(rng.standard_normal((n, n)), jnp.dtype(dtype))
    fn = jax.jit(lambda a, b: jnp.dot(a, b, preferred_element_type=jnp.float32))
    return 2 * n ** 3 / _time(fn, (a, b), runs) / 1e9


def _cached_params(preset, params_cache):
    """Random weights of `preset`, drawn once (the cache holds one preset at a time)."""
    if preset not in params_cache:
        params_cache.clear()
        params_cache[preset] = random_params(get_config(preset))
    return params_cache[preset]


def _options(cfg, which: str) -> dict:
    """"library": the XLA options `predict` compiles `cfg` with (`ps_jax.xla_options`);
    "xla": XLA's defaults."""
    return dict(xla_options.compiler_options(cfg)) if which == "library" else {}


@contextlib.contextmanager
def _convolutions(form: str):
    """"library": the convolutions `ops.conv2d` picks (`ps_jax.winograd` where planned);
    "xla": XLA's convolution everywhere (PS_JAX_WINOGRAD=0 while tracing)."""
    old = os.environ.get(winograd.SWITCH)
    if form == "xla":
        os.environ[winograd.SWITCH] = "0"
    try:
        yield
    finally:
        if old is None:
            os.environ.pop(winograd.SWITCH, None)
        else:
            os.environ[winograd.SWITCH] = old


def _compiled_forward(params, cfg, left, right, iters, options, convs):
    """The inference as `predict` compiles it -> (run(params, left, right), compile
    seconds, XLA temporaries MiB, backbone options or None): one program, or DINOv2's
    program (`xla_options.backbone_options`, "library" only) and then the rest's."""
    opts = _options(cfg, options)
    backbone = xla_options.backbone_options(cfg) if options == "library" else None
    t0 = time.perf_counter()
    with _convolutions(convs):
        if backbone is None:
            fn = jax.jit(lambda p, l, r: forward(p, cfg, l, r, iters)["disp"])
            programs = [fn.lower(params, left, right).compile(compiler_options=opts or None)]
            run = programs[0]
        else:
            vit = jax.jit(lambda p, l, r: encode_vit(p, cfg, l, r))
            vit_out = jax.eval_shape(vit, params, left, right)
            rest = jax.jit(lambda p, l, r, v: forward(p, cfg, l, r, iters, vit_out=v)["disp"])
            programs = [vit.lower(params, left, right).compile(compiler_options=dict(backbone) or None),
                        rest.lower(params, left, right, vit_out).compile(compiler_options=opts or None)]
            run = lambda p, l, r: programs[1](p, l, r, programs[0](p, l, r))  # noqa: E731
    compile_s = time.perf_counter() - t0
    mems = [c.memory_analysis() for c in programs]
    temps = [getattr(m, "temp_size_in_bytes", 0) / 2 ** 20 for m in mems if m is not None]
    return run, compile_s, (max(temps) if temps else None), backbone


def bench_case(preset, h, w, iters, dtype, runs, params_cache, flops_cache=None, options="library",
               convs="library"):
    cfg = get_config(preset).replace(dtype=dtype)
    params = _cached_params(preset, params_cache)
    if flops_cache is not None and (preset, h, w, dtype) not in flops_cache:
        flops_cache[(preset, h, w, dtype)] = flop_accounting(params, cfg, h, w)
    rng = np.random.default_rng(0)
    left = jnp.asarray(rng.uniform(0, 255, (1, h, w, 3)).astype(np.float32))
    right = jnp.roll(left, -8, axis=2)
    run, compile_s, temp_mb, backbone = _compiled_forward(params, cfg, left, right, iters, options, convs)
    sec = _time(run, (params, left, right), runs)
    row = dict(preset=preset, size=[h, w], iters=iters, dtype=dtype, compile_s=round(compile_s, 2),
               seconds=round(sec, 4), xla_temp_mb=None if temp_mb is None else round(temp_mb, 1),
               peak_rss_mb=round(_rss_mb(), 1), device=jax.devices()[0].device_kind,
               xla_options=_options(cfg, options), convolutions=convs)
    if backbone is not None:
        row["backbone_xla_options"] = dict(backbone)  # DINOv2 compiled as a program of its own
    if flops_cache is not None:
        f = flops_cache[(preset, h, w, dtype)]
        total = f["fixed_gflop"] + iters * f["per_iter_gflop"]
        row.update(gflop=round(total, 3), gflop_per_s=round(total / sec, 1))
    return row


def _native_3d(next_fun, args, kwargs, context):
    """Flax method interceptor: 3-D Conv / ConvTranspose layers on XLA's native
    conv_general_dilated / conv_transpose, the same parameters and bias."""
    from .layers import Conv, ConvTranspose
    m = context.module
    if context.method_name != "__call__" or not isinstance(m, (Conv, ConvTranspose)) or m.ndim != 3:
        return next_fun(*args, **kwargs)
    x = args[0]
    k = m.get_variable("params", "kernel").astype(x.dtype)
    dn = ("NDHWC", "DHWIO", "NDHWC")
    if isinstance(m, Conv):
        y = jax.lax.conv_general_dilated(x, k, (m.stride,) * 3, [(m.padding, m.padding)] * 3,
                                         dimension_numbers=dn)
    else:  # k4 s2 p1, the only 3-D transposed conv the model has
        y = jax.lax.conv_transpose(x, jnp.swapaxes(k, -1, -2), (2, 2, 2), [(2, 2)] * 3,
                                   dimension_numbers=dn, transpose_kernel=True)
    if m.use_bias:
        y = y + m.get_variable("params", "bias").astype(y.dtype)
    return y


def hourglass_apply(ops3d: str = "folded"):
    """`apply(params, volume, feats)` of the 3-D hourglass with its 3-D convolutions
    as the model computes them ("folded": depth taps folded into 2-D convolutions,
    transposed convs as sub-pixel convolutions) or on XLA's native 3-D ops ("native")."""
    from .cost_volume import Hourglass
    if ops3d not in OPS3D:
        raise ValueError(f"ops3d must be one of {OPS3D}, got {ops3d!r}")

    def apply(params, vol, feats):
        hg = Hourglass(vol.shape[-1])
        if ops3d == "native":
            with nn.intercept_methods(_native_3d):
                return hg.apply(params, vol, feats)
        return hg.apply(params, vol, feats)

    return apply


def hourglass_params(groups: int, vol, feats, seed: int = 0):
    """Random hourglass params (shapes by jax.eval_shape; XLA:CPU takes a minute to
    compile the RNG kernels of a jitted Flax init). Kernels U(+-1/sqrt(fan_in))."""
    from .cost_volume import Hourglass
    shapes = jax.eval_shape(Hourglass(groups).init, jax.random.PRNGKey(0), vol, feats)
    rng = np.random.default_rng(seed)

    def draw(s):
        bound = 1.0 / np.sqrt(max(int(np.prod(s.shape[:-1])), 1))
        return jnp.asarray(rng.uniform(-bound, bound, s.shape).astype(np.float32))

    return jax.tree_util.tree_map(draw, shapes)


def bench_hourglass(preset, h, w, runs):
    """The hourglass with the model's 3-D ops vs XLA's native conv3d / conv_transpose
    on the same weights."""
    cfg = get_config(preset)
    g, d = cfg.gwc_group, cfg.num_disp
    hh, ww = h // 4, w // 4
    rng = np.random.default_rng(0)
    vol = jnp.asarray(rng.standard_normal((1, d, hh, ww, g)).astype(np.float32))
    feats = [jnp.asarray(rng.standard_normal((1, hh >> i, ww >> i, c)).astype(np.float32))
             for i, c in enumerate(cfg.feat_dim)]
    p = hourglass_params(g, vol, feats)
    ours = jax.jit(hourglass_apply("folded"))
    native = jax.jit(hourglass_apply("native"))
    out = {"preset": preset, "size": [h, w], "part": "hourglass", "ours_s": round(_time(ours, (p, vol, feats), runs), 4),
           "native_s": round(_time(native, (p, vol, feats), runs), 4)}
    out["max_abs_diff"] = float(jnp.abs(native(p, vol, feats) - ours(p, vol, feats)).max())
    return out


def stage_programs(params, cfg: PromptStereoConfig, h: int, w: int, batch: int = 1):
    """The fixed part's stages as separate jitted programs with their inputs:
    {name: (fn, args)} for the ViT (both views), the mono head (left view), the stereo
    head, the feature transfer, the whole FNet, the whole initial stage (to the fused
    initial disparity) and the model with 0 iterations (+ hidden-state heads, mask and
    upsampling). Each later program includes the earlier ones' work."""
    from .dpt import DPTHead
    from .features import FeatTransfer
    from .model import FNet, InitialStage, normalize_image, split_params
    from .vit import DinoVisionTransformer

    enc, _ = split_params(params)
    fp = enc["fnet"]
    rng = np.random.default_rng(0)
    left = jnp.asarray(rng.uniform(0, 255, (batch, h, w, 3)).astype(np.float32))
    right = jnp.roll(left, -8, axis=2)
    vit_in = jnp.concatenate([normalize_image(left)[1], normalize_image(right)[1]], 0).astype(cfg.dtype)
    vit = DinoVisionTransformer(cfg.vit)
    head = DPTHead(cfg.features, cfg.out_channels)
    run_vit = jax.jit(lambda p, x: vit.apply({"params": p}, x)[0])
    maps = run_vit(fp["pretrained"], vit_in)
    run_stereo = jax.jit(lambda p, m: head.apply({"params": p}, m, False))
    paths = run_stereo(fp["stereo_head"], maps)
    ft = FeatTransfer(cfg.feat_dim)
    return {
        "vit": (run_vit, (fp["pretrained"], vit_in)),
        "mono_head": (jax.jit(lambda p, m: head.apply({"params": p}, [x[:batch] for x in m], True)),
                      (fp["mono_head"], maps)),
        "stereo_head": (run_stereo, (fp["stereo_head"], maps)),
        "feat_transfer": (jax.jit(lambda p, q: ft.apply({"params": p}, q)), (fp["feat_transfer"], paths)),
        "fnet": (jax.jit(lambda p, x: [FNet(cfg).apply({"params": p}, x, batch)[k]
                                       for k in ("feats", "mono_ctx", "mono_depth")]), (fp, vit_in)),
        "initial_stage": (jax.jit(lambda p, l, r: InitialStage(cfg).apply({"params": p}, l, r)["disp0"]),
                          (enc, left, right)),
        "iters_0": (jax.jit(lambda p, l, r: forward(p, cfg, l, r, 0)["disp"]), (params, left, right)),
    }


def bench_stages(preset, h, w, dtype, runs, params_cache, options="library"):
    """One row per stage of the fixed part: seconds, GFLOP (XLA's cost analysis of the
    compiled stage) and GFLOP/s."""
    cfg = get_config(preset).replace(dtype=dtype)
    rows = []
    for name, (fn, args) in stage_programs(_cached_params(preset, params_cache), cfg, h, w).items():
        compiled = fn.lower(*args).compile(compiler_options=_options(cfg, options) or None)
        sec = _time(compiled, args, runs)
        gflop = _flops(compiled.cost_analysis()) / 1e9
        rows.append(dict(preset=preset, size=[h, w], dtype=dtype, stage=name, seconds=round(sec, 4),
                         gflop=round(gflop, 2), gflop_per_s=round(gflop / sec, 1)))
    return rows


def _fit(rows, flops):
    x = np.array([r["iters"] for r in rows], float)
    y = np.array([r["seconds"] for r in rows], float)
    slope, icpt = np.polyfit(x, y, 1)
    fit = dict(fit="seconds = fixed + per_iter * iters", fixed_s=round(icpt, 4), per_iter_s=round(slope, 4))
    if flops is not None:
        fit.update(fixed_gflop=round(flops["fixed_gflop"], 3), per_iter_gflop=round(flops["per_iter_gflop"], 3),
                   fixed_gflop_per_s=round(flops["fixed_gflop"] / icpt, 1) if icpt > 0 else None,
                   per_iter_gflop_per_s=round(flops["per_iter_gflop"] / slope, 1) if slope > 0 else None)
    return fit


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", nargs="+", default=["tiny", "small", "vitl"])
    ap.add_argument("--size", type=int, nargs=2, action="append", metavar=("H", "W"),
                    help="input height and width, multiples of 32; repeat for several (default 256 512)")
    ap.add_argument("--iters", nargs="+", type=int, default=[4, 8, 16, 32])
    ap.add_argument("--dtype", nargs="+", default=["float32"])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--hourglass", action="store_true")
    ap.add_argument("--stages", action="store_true",
                    help="also time the fixed part stage by stage (ViT, heads, feature transfer, ...)")
    ap.add_argument("--xla-options", choices=("library", "xla"), default="library",
                    help="library: the XLA options predict compiles with (ps_jax.xla_options); xla: XLA's defaults")
    ap.add_argument("--convolutions", choices=("library", "xla"), default="library",
                    help="library: the 3x3 convolutions predict traces (ps_jax.winograd where planned); "
                         "xla: XLA's convolution everywhere")
    ap.add_argument("--no-flops", action="store_true", help="skip the FLOP accounting")
    ap.add_argument("--no-peak", action="store_true", help="skip the float32 / bfloat16 matmul peak probe")
    args = ap.parse_args(argv)
    sizes = args.size or [[256, 512]]
    bad = [f"{h}x{w}" for h, w in sizes if h % 32 or w % 32 or min(h, w) < 64]
    if bad:
        ap.error(f"--size must be multiples of 32 and at least 64, got {', '.join(bad)}")
    if not args.no_peak:
        print(json.dumps(dict(part="matmul_peak", n=2048, device=jax.devices()[0].device_kind,
                              float32_gflop_per_s=round(matmul_peak("float32"), 1),
                              bfloat16_gflop_per_s=round(matmul_peak("bfloat16"), 1))), flush=True)
    cache, flops = {}, None if args.no_flops else {}
    for preset in args.preset:
        for h, w in sizes:
            if args.hourglass:
                print(json.dumps(bench_hourglass(preset, h, w, args.runs)), flush=True)
            for dtype in args.dtype:
                if args.stages:
                    for row in bench_stages(preset, h, w, dtype, args.runs, cache, args.xla_options):
                        print(json.dumps(row), flush=True)
                rows = []
                for it in args.iters:
                    r = bench_case(preset, h, w, it, dtype, args.runs, cache, flops, args.xla_options,
                                   args.convolutions)
                    rows.append(r)
                    print(json.dumps(r), flush=True)
                if len(rows) >= 2:  # linear fit: fixed cost + per-iteration cost
                    print(json.dumps(dict(preset=preset, size=[h, w], dtype=dtype,
                                          **_fit(rows, None if flops is None else flops[(preset, h, w, dtype)]))),
                          flush=True)


if __name__ == "__main__":
    main()
