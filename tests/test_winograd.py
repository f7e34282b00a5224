"""Winograd F(2x2, 3x3) convolutions: torch's Conv2d(3, padding 1) to float32
rounding at odd sizes, batches and widths that are no block multiple; gradients; the
shapes `plan` gives it; `ops.conv2d` taking it exactly where asked and planned; the
recurrent unit's layers asking, the rest not."""
import numpy as np
import pytest

torch = pytest.importorskip("torch")
import torch.nn.functional as F  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from ps_jax import ops, winograd  # noqa: E402


def _case(b, h, w, c, o, seed=0):
    rng = np.random.default_rng(seed)
    x = rng.standard_normal((b, h, w, c)).astype(np.float32)
    k = (rng.standard_normal((3, 3, c, o)) / np.sqrt(9 * c)).astype(np.float32)
    return x, k


def _torch_conv(x, k, dtype):
    y = F.conv2d(torch.from_numpy(x.transpose(0, 3, 1, 2)).to(dtype),
                 torch.from_numpy(k.transpose(3, 2, 0, 1)).to(dtype), padding=1)
    return y.numpy().transpose(0, 2, 3, 1)


@pytest.mark.parametrize("shape, block", [
    ((1, 32, 64, 128, 128), (16, 64)),
    ((2, 37, 45, 130, 129), (16, 32)),  # odd sizes: padded up to whole blocks, cropped
    ((3, 17, 70, 128, 136), (16, 32)),
    ((1, 20, 100, 136, 128), (16, 64)),
])
def test_conv3x3_is_torchs_conv_to_float32_rounding(shape, block):
    x, k = _case(*shape)
    ref64 = _torch_conv(x.astype(np.float64), k.astype(np.float64), torch.float64)
    ref32 = _torch_conv(x, k, torch.float32)
    ours = np.asarray(jax.jit(winograd.conv3x3, static_argnums=2)(x, k, block))
    assert ours.shape == ref64.shape and ours.dtype == np.float32
    err, torch_err = np.abs(ours - ref64).max(), np.abs(ref32 - ref64).max()
    scale = np.abs(ref64).max()
    # as close to the exact result as torch's own float32 convolution (within 2x)
    assert err < 2 * torch_err + 1e-7 and err < 1e-6 * scale * 10, (err, torch_err, scale)


def test_conv3x3_gradients_match_the_direct_convolution():
    x, k = _case(2, 34, 40, 128, 128, seed=1)
    g = np.random.default_rng(2).standard_normal((2, 34, 40, 128)).astype(np.float32)

    def direct(a, b):
        return jax.lax.conv_general_dilated(a, b, (1, 1), ((1, 1), (1, 1)), dimension_numbers=("NHWC", "HWIO", "NHWC"),
                                            precision=jax.lax.Precision.HIGHEST)

    def loss(conv):
        return jax.jit(jax.grad(lambda a, b: jnp.sum(conv(a, b) * g), argnums=(0, 1)))

    ours = loss(lambda a, b: winograd.conv3x3(a, b, (16, 32)))(x, k)
    ref = loss(direct)(x, k)
    for a, b in zip(ours, ref):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=0, atol=1e-5 * float(np.abs(b).max()))


def test_in_a_loop_each_kernel_is_transformed_where_it_is_used():
    """Three convolutions per step of a loop: XLA would hoist the three kernel
    transforms out of the loop and hold them all (and a copy of one shared zero
    buffer per convolution) for the whole loop. Measured (Eigen, 32x64, 256
    channels): one call 14.3 MiB of temporaries, the loop 24.3 MiB, 38.3 MiB hoisted."""
    eigen = {"xla_cpu_experimental_ynn_fusion_type": ""}
    x = jax.ShapeDtypeStruct((1, 32, 64, 256), jnp.float32)
    k = jax.ShapeDtypeStruct((3, 3, 256, 256), jnp.float32)
    block = winograd.plan(x.shape, k.shape, jnp.float32, avx512=False)

    def loop(y, k1, k2, k3):
        step = lambda i, a: winograd.conv3x3(winograd.conv3x3(winograd.conv3x3(a, k1, block), k2, block), k3, block)
        return jax.lax.fori_loop(0, 4, step, y)

    def temps(fn, *args):
        return jax.jit(fn).lower(*args).compile(eigen).memory_analysis().temp_size_in_bytes

    one = temps(lambda y, k1: winograd.conv3x3(y, k1, block), x, k)
    in_loop = temps(loop, x, k, k, k)
    transformed, activation = 16 * 256 * 256 * 4, 32 * 64 * 256 * 4
    # the loop's carry and its copy, and at most two transformed kernels beyond one call
    assert in_loop <= one + 2 * transformed + 2 * activation, (one, in_loop)


def test_plan_takes_only_the_shapes_measured_ahead():
    f32 = np.float32
    assert winograd.plan((1, 64, 128, 256), (3, 3, 256, 256), f32, False) == (16, 64)
    assert winograd.plan((1, 48, 96, 256), (3, 3, 256, 256), f32, False) == (16, 32)  # 96 = 3 x 32
    assert winograd.plan((4, 32, 64, 768), (3, 3, 768, 256), f32, False) == (16, 64)
    assert winograd.plan((1, 64, 128, 64), (3, 3, 64, 64), f32, False) is None  # narrow channels
    assert winograd.plan((1, 64, 128, 256), (3, 3, 256, 64), f32, False) is None
    assert winograd.plan((1, 16, 32, 256), (3, 3, 256, 256), f32, False) is None  # a small image
    assert winograd.plan((1, 64, 128, 256), (3, 3, 256, 256), jnp.bfloat16, False) is None
    assert winograd.plan((1, 64, 128, 256), (3, 3, 256, 256), np.float64, False) is None
    assert winograd.plan((1, 64, 128, 256), (1, 1, 256, 256), f32, False) is None
    # measured on x86 without AVX-512 only: elsewhere XLA's convolution
    assert winograd.plan((1, 64, 128, 256), (3, 3, 256, 256), f32, True) is None


def test_conv2d_takes_winograd_exactly_where_asked_and_planned():
    x, k = _case(1, 32, 64, 128, 128, seed=3)
    block = winograd.plan(x.shape, k.shape, x.dtype)

    def conv(stride, padding, use):
        return np.asarray(jax.jit(lambda a, b: ops.conv2d(a, b, stride, padding, winograd=use))(x, k))

    def direct(stride, padding):
        return np.asarray(jax.lax.conv_general_dilated(x, k, (stride,) * 2, ((padding, padding),) * 2,
                                                       dimension_numbers=("NHWC", "HWIO", "NHWC")))

    if block is not None:
        assert block == (16, 64)
        np.testing.assert_array_equal(conv(1, 1, True),
                                      np.asarray(jax.jit(winograd.conv3x3, static_argnums=2)(x, k, block)))
    # not asked for (the layers outside the recurrent unit), stride 2 or no padding: XLA's
    np.testing.assert_array_equal(conv(1, 1, False), direct(1, 1))
    np.testing.assert_array_equal(conv(2, 1, True), direct(2, 1))
    np.testing.assert_array_equal(conv(1, 0, True), direct(1, 0))


def test_the_switch_turns_it_off(monkeypatch):
    shape = ((1, 64, 128, 256), (3, 3, 256, 256), np.float32)
    assert winograd.plan(*shape, avx512=False) == (16, 64)
    monkeypatch.setenv(winograd.SWITCH, "0")
    assert winograd.plan(*shape, avx512=False) is None


def test_an_artefact_for_a_gpu_keeps_xlas_convolution():
    """The choice is made per platform at lowering: exported for CUDA from this CPU, the
    program holds the direct convolution and none of Winograd's batched products."""
    x, k = _case(1, 32, 64, 128, 128, seed=4)
    fn = jax.jit(lambda a, b: ops.conv2d(a, b, 1, 1, winograd=True))
    cuda = jax.export.export(fn, platforms=("cuda",))(x, k).mlir_module()
    assert "stablehlo.convolution" in cuda and "stablehlo.dot_general" not in cuda
    if winograd.plan(x.shape, k.shape, x.dtype) is not None:
        cpu = jax.export.export(fn, platforms=("cpu",))(x, k).mlir_module()
        assert "stablehlo.dot_general" in cpu and "stablehlo.convolution" not in cpu


def test_only_the_recurrent_units_convolutions_ask_for_it(monkeypatch):
    """Traced at ViT-L's widths (shapes only): the initial stage (DPT heads, features,
    contexts: once per pair, where Winograd saved no time and cost memory) asks for it
    nowhere; the whole forward asks for the unit's 3x3 convolutions: per step the gates
    of levels 1-3 and level 0's in three parts (one per input; the cues' parts shared with
    the prompt blocks), 14 in the PRU's residual units, 5 in the cue encoders, the
    disparity head's first, and once per pair the structure context's two (its branch
    and its part of the fusing convolution) and the mask's."""
    from ps_jax import trace_cache
    from ps_jax.config import get_config
    from ps_jax.model import InitialStage, forward, split_params

    seen = []
    real = winograd.plan

    def spy(shape, kernel_shape, dtype, avx512=None):
        seen.append(tuple(shape))
        return real(shape, kernel_shape, dtype, avx512=False)

    cfg = get_config("vitl")
    x = jax.ShapeDtypeStruct((1, 256, 512, 3), np.float32)
    shapes = trace_cache.param_shapes(cfg)
    monkeypatch.setattr(winograd, "plan", spy)
    jax.eval_shape(lambda p, l, r: InitialStage(cfg).apply({"params": split_params(p)[0]}, l, r)["disp0"],
                   shapes, x, x)
    assert seen == []
    jax.eval_shape(lambda p, l, r: forward(p, cfg, l, r, 2)["disp"], shapes, x, x)
    assert len(seen) == 3 + 3 + 14 + 5 + 1 + 3, len(seen)  # the scan's body is traced once
    assert sum(real(s, (3, 3, s[-1], 256), np.float32, avx512=False) is not None for s in seen) >= 20
