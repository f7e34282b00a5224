"""Op-level parity against torch.nn.functional on random inputs (float32)."""
import numpy as np
import pytest

torch = pytest.importorskip("torch", reason="op parity needs torch (pip install 'ps-jax[torch]')")
import torch.nn.functional as F  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from ps_jax import ops  # noqa: E402

rng = np.random.default_rng(0)


def t(x):
    return torch.from_numpy(np.ascontiguousarray(x))


def to_nhwc(x):
    return x.numpy().transpose(0, 2, 3, 1) if x.ndim == 4 else x.numpy().transpose(0, 2, 3, 4, 1)


@pytest.mark.parametrize("length", [1, 7, 48])
def test_sample_linear_zeros_matches_grid_sample(length):
    vals = rng.standard_normal((5, length)).astype(np.float32)
    coords = rng.uniform(-3, length + 2, (5, 9)).astype(np.float32)
    coords[0, :3] = [-0.5, 0.0, length - 1]  # half-out, exact edges
    # torch: image (N,1,1,L), grid normalised as the original's bilinear_sampler does
    xg = 2 * t(coords) / max(length - 1, 1) - 1 if length > 1 else t(coords) * 0 - 1
    grid = torch.stack([xg, torch.zeros_like(xg)], -1)[:, None]
    ref = F.grid_sample(t(vals)[:, None, None], grid, align_corners=True)[:, 0, 0].numpy()
    for mode in ("gather", "tent"):
        ours = np.asarray(ops.sample_linear_zeros(jnp.asarray(vals), ops.grid_sample_coord(jnp.asarray(coords), length), mode))
        assert np.abs(ours - ref).max() < 1e-5, mode


@pytest.mark.parametrize("hw,out", [((16, 32), (8, 16)), ((3, 5), (6, 10)), ((64, 128), (56, 112)), ((7, 9), (7, 9))])
def test_resize_bilinear_align_corners(hw, out):
    x = rng.standard_normal((2, 3) + hw).astype(np.float32) * 50
    ref = F.interpolate(t(x), size=out, mode="bilinear", align_corners=True)
    ours = ops.resize_bilinear_ac(jnp.asarray(x.transpose(0, 2, 3, 1)), *out)
    assert np.abs(np.asarray(ours) - to_nhwc(ref)).max() / 50 < 1e-6


@pytest.mark.parametrize("hw,out", [((16, 32), (8, 16)), ((3, 5), (6, 10)), ((24, 48), (48, 96))])
def test_resize_gradients_are_torchs(hw, out):
    """The taps' forward pairs with the matrices' derivative: reverse mode gives
    torch's input gradient, forward mode the resized tangent."""
    import jax
    x = rng.standard_normal((2, 3) + hw).astype(np.float32)
    g = rng.standard_normal((2, 3) + out).astype(np.float32)
    xt = t(x).requires_grad_(True)
    F.interpolate(xt, size=out, mode="bilinear", align_corners=True).backward(t(g))
    f = lambda a: ops.resize_bilinear_ac(a, *out)  # noqa: E731
    xj = jnp.asarray(x.transpose(0, 2, 3, 1))
    _, vjp = jax.vjp(f, xj)
    ours = np.asarray(vjp(jnp.asarray(g.transpose(0, 2, 3, 1)))[0])
    ref = xt.grad.numpy().transpose(0, 2, 3, 1)
    assert np.abs(ours - ref).max() / np.abs(ref).max() < 1e-6
    tangent = rng.standard_normal(xj.shape).astype(np.float32)
    _, jv = jax.jvp(f, (xj,), (jnp.asarray(tangent),))
    assert np.abs(np.asarray(jv) - np.asarray(f(jnp.asarray(tangent)))).max() < 1e-5


def _tied_rows(n, rows=48):
    """Rows full of ties, both zeros' signs and (one row in three) NaNs."""
    r = np.random.default_rng(n)
    x = np.round(r.standard_normal((rows, n)) * r.choice([0.3, 1.0, 3.0], (rows, 1))).astype(np.float32)
    x[x == 0] = np.where(r.random(int((x == 0).sum())) < 0.5, -0.0, 0.0)
    x[::3][r.random((len(x[::3]), n)) < 0.2] = np.nan
    return x


def test_nanmedian_rows_is_nanquantile_bit_for_bit():
    """The sort-free median selects the elements a stable sort would: values (signed
    zeros included) and gradients equal jnp.nanquantile's exactly."""
    import jax
    cases = [_tied_rows(n) for n in (1, 2, 7, 8, 99, 100)]
    cases += [rng.standard_normal((2, 18432)).astype(np.float32) * 40,
              np.array([[np.nan] * 5, [1.0, -np.inf, np.nan, np.inf, 2.0]], np.float32)]
    ours_f, ref_f = jax.jit(ops.nanmedian_rows), jax.jit(lambda a: jnp.nanquantile(a, 0.5, axis=1))
    grad = lambda f: jax.jit(jax.grad(lambda a: jnp.sum(jnp.nan_to_num(f(a)) * jnp.arange(1.0, a.shape[0] + 1))))  # noqa: E731
    for x in cases:
        xj = jnp.asarray(x)
        ours, ref = np.asarray(ours_f(xj)), np.asarray(ref_f(xj))
        assert np.array_equal(ours, ref, equal_nan=True) and np.array_equal(np.signbit(ours), np.signbit(ref)), x
        assert np.array_equal(np.asarray(grad(ops.nanmedian_rows)(xj)), np.asarray(grad(ref_f)(xj))), x


@pytest.mark.parametrize("gh,gw", [(4, 8), (6, 10), (24, 48), (37, 20)])
def test_bicubic_pos_embed_interpolation(gh, gw):
    from ps_jax.vit import interpolate_pos_embed
    pe = rng.standard_normal((1, 1 + 37 * 37, 16)).astype(np.float32) * 0.1
    grid = t(pe[:, 1:]).reshape(1, 37, 37, 16).permute(0, 3, 1, 2)
    ref = F.interpolate(grid, mode="bicubic", antialias=False, align_corners=False,
                        scale_factor=((gh + 0.1) / 37, (gw + 0.1) / 37))
    ref = ref.permute(0, 2, 3, 1).reshape(1, -1, 16).numpy()
    ours = np.asarray(interpolate_pos_embed(jnp.asarray(pe), 37, gh, gw))
    assert np.abs(ours[:, 0] - pe[:, 0]).max() == 0
    assert np.abs(ours[:, 1:] - ref).max() / np.abs(ref).max() < 1e-5  # one-op bound


@pytest.mark.parametrize("k,s,p,op", [(4, 4, 0, 0), (2, 2, 0, 0), (3, 2, 1, 1), (4, 2, 1, 0)])
def test_conv_transpose2d(k, s, p, op):
    x = rng.standard_normal((2, 6, 5, 7)).astype(np.float32)
    w = rng.standard_normal((6, 4, k, k)).astype(np.float32) * 0.2
    ref = F.conv_transpose2d(t(x), t(w), stride=s, padding=p, output_padding=op)
    ours = ops.conv_transpose2d(jnp.asarray(x.transpose(0, 2, 3, 1)), jnp.asarray(w.transpose(2, 3, 0, 1)), s, p, op)
    assert np.abs(np.asarray(ours) - to_nhwc(ref)).max() < 1e-5


def test_conv_transpose3d_k4s2p1():
    x = rng.standard_normal((2, 5, 3, 4, 6)).astype(np.float32)
    w = rng.standard_normal((5, 3, 4, 4, 4)).astype(np.float32) * 0.2
    ref = F.conv_transpose3d(t(x), t(w), stride=2, padding=1)
    ours = ops.conv_transpose3d_k4s2p1(jnp.asarray(x.transpose(0, 2, 3, 4, 1)), jnp.asarray(w.transpose(2, 3, 4, 0, 1)))
    assert np.abs(np.asarray(ours) - to_nhwc(ref)).max() < 1e-5


@pytest.mark.parametrize("k,s,p", [(3, 1, 1), (3, 2, 1), (1, 1, 0)])
def test_conv3d_folded(k, s, p):
    x = rng.standard_normal((2, 4, 8, 6, 10)).astype(np.float32)
    w = rng.standard_normal((5, 4, k, k, k)).astype(np.float32) * 0.2
    ref = F.conv3d(t(x), t(w), stride=s, padding=p)
    ours = ops.conv3d(jnp.asarray(x.transpose(0, 2, 3, 4, 1)), jnp.asarray(w.transpose(2, 3, 4, 1, 0)), s, p)
    assert np.abs(np.asarray(ours) - to_nhwc(ref)).max() < 1e-5


@pytest.mark.parametrize("k,s,p", [(3, 2, 1), (14, 14, 0), (7, 1, 3)])
def test_conv2d_explicit_padding(k, s, p):
    x = rng.standard_normal((1, 3, 28, 42)).astype(np.float32)
    w = rng.standard_normal((5, 3, k, k)).astype(np.float32) * 0.1
    ref = F.conv2d(t(x), t(w), stride=s, padding=p)
    ours = ops.conv2d(jnp.asarray(x.transpose(0, 2, 3, 1)), jnp.asarray(w.transpose(2, 3, 1, 0)), s, p)
    assert np.abs(np.asarray(ours) - to_nhwc(ref)).max() < 1e-5


@pytest.mark.parametrize("b,c,o,k,p,hw", [
    (2, 1, 32, 7, 3, (37, 45)),   # the prompt encoders' 7x7 on a 1-channel map
    (1, 1, 4, 5, 0, (9, 11)),
    (1, 64, 1, 3, 1, (20, 30)),   # the disparity head's last conv
    (30, 24, 1, 3, 1, (96, 128)),  # the classifier over folded disparities: 5 batch chunks of 6
    (3, 5, 1, 3, 0, (10, 12)),
])
def test_conv2d_tap_forms_are_torchs_conv(b, c, o, k, p, hw):
    x = rng.standard_normal((b, c) + hw).astype(np.float32)
    w = (rng.standard_normal((o, c, k, k)) / np.sqrt(c * k * k)).astype(np.float32)
    assert ops._tap_form(jnp.zeros((1, 4, 4, c)), jnp.zeros((k, k, c, o))) is not None
    ref64 = to_nhwc(F.conv2d(t(x).double(), t(w).double(), padding=p))
    ref32 = to_nhwc(F.conv2d(t(x), t(w), padding=p))
    ours = np.asarray(jax.jit(lambda a, v: ops.conv2d(a, v, 1, p))(x.transpose(0, 2, 3, 1), w.transpose(2, 3, 1, 0)))
    assert ours.shape == ref64.shape and ours.dtype == np.float32
    # as close to the exact result as torch's own float32 convolution (within 2x)
    err, torch_err = np.abs(ours - ref64).max(), np.abs(ref32 - ref64).max()
    assert err <= 2 * torch_err + 1e-7, (err, torch_err)


def test_conv2d_tap_forms_gradients_are_the_direct_convs():
    x = rng.standard_normal((4, 18, 22, 8)).astype(np.float32)
    for kernel in (rng.standard_normal((7, 7, 1, 6)).astype(np.float32), rng.standard_normal((3, 3, 8, 1)).astype(np.float32)):
        xi = x[..., :kernel.shape[2]]
        p = kernel.shape[0] // 2
        g = rng.standard_normal(xi.shape[:3] + kernel.shape[-1:]).astype(np.float32)

        def direct(a, v):
            return jax.lax.conv_general_dilated(a, v, (1, 1), [(p, p)] * 2, dimension_numbers=("NHWC", "HWIO", "NHWC"),
                                                precision=jax.lax.Precision.HIGHEST)

        grads = [jax.jit(jax.grad(lambda a, v, f=f: jnp.sum(f(a, v) * g), argnums=(0, 1)))(xi, kernel)
                 for f in (lambda a, v: ops.conv2d(a, v, 1, p), direct)]
        for a, r in zip(*grads):
            np.testing.assert_allclose(np.asarray(a), np.asarray(r), rtol=0, atol=1e-5 * float(np.abs(r).max()))


def test_conv2d_keeps_xlas_conv_where_taps_do_not_apply():
    for x, k in [((1, 8, 8, 1), (1, 1, 1, 8)), ((1, 8, 8, 4), (3, 3, 4, 4)), ((1, 8, 8, 1), (3, 3, 1, 1))]:
        assert ops._tap_form(jnp.zeros(x), jnp.zeros(k)) is None
    assert ops._tap_form(jnp.zeros((1, 8, 8, 1), jnp.bfloat16), jnp.zeros((7, 7, 1, 8), jnp.bfloat16)) is None


@pytest.mark.parametrize("shape", [(2, 5, 9, 13), (2, 3, 4, 6, 8)])
def test_instance_norm(shape):
    x = (rng.standard_normal(shape) * 3 + 7).astype(np.float32)
    ref = F.instance_norm(t(x), eps=1e-5)
    xs = x.transpose(0, 2, 3, 1) if x.ndim == 4 else x.transpose(0, 2, 3, 4, 1)
    assert np.abs(np.asarray(ops.instance_norm(jnp.asarray(xs))) - to_nhwc(ref)).max() < 1e-5


def test_avg_pools():
    x = rng.standard_normal((2, 4, 9, 14)).astype(np.float32)
    ref = F.avg_pool2d(t(x), 3, stride=2, padding=1, count_include_pad=True)
    ours = ops.avg_pool_3s2p1(jnp.asarray(x.transpose(0, 2, 3, 1)))
    assert np.abs(np.asarray(ours) - to_nhwc(ref)).max() < 1e-6
    v = rng.standard_normal((6, 1, 1, 47)).astype(np.float32)  # odd: torch drops the last
    ref = F.avg_pool2d(t(v), (1, 2), stride=(1, 2)).numpy()[:, 0, 0]
    assert np.abs(np.asarray(ops.avg_pool_pairs(jnp.asarray(v[:, 0, 0]), axis=1)) - ref).max() < 1e-6


def test_unfold3x3():
    x = rng.standard_normal((2, 1, 5, 7)).astype(np.float32)
    ref = F.unfold(t(x), 3, padding=1).reshape(2, 9, 5, 7).numpy().transpose(0, 2, 3, 1)
    assert np.array_equal(np.asarray(ops.unfold3x3(jnp.asarray(x[:, 0]))), ref)


def test_normalize_disparity_matches_nanquantile():
    x = (rng.standard_normal((3, 16, 32)) * 4 + 10).astype(np.float32)
    shift = torch.nanquantile(t(x).flatten(1), 0.5, dim=1)
    scale = (t(x) - shift[:, None, None]).abs().mean((1, 2))
    ref = ((t(x) - shift[:, None, None]) / scale[:, None, None]).numpy()
    ours, s, sh = ops.normalize_disparity(jnp.asarray(x))
    assert np.abs(np.asarray(sh) - shift.numpy()).max() < 1e-5
    assert np.abs(np.asarray(s) - scale.numpy()).max() < 1e-5
    assert np.abs(np.asarray(ours) - ref).max() < 1e-5
    # the lower median (torch.median) would differ on an even count
    assert np.abs(torch.median(t(x[0]).flatten()).numpy() - shift[0].numpy()) > 0


def test_normalize_disparity_constant_is_finite():
    x = jnp.full((2, 8, 8), 3.0)
    n, s, sh = ops.normalize_disparity(x)
    assert np.all(np.asarray(n) == 0) and np.all(np.asarray(s) == 0) and np.all(np.asarray(sh) == 3.0)


def test_warp_rows_matches_grid_sample():
    feat = rng.standard_normal((2, 3, 6, 11)).astype(np.float32)
    disp = rng.uniform(-3, 14, (2, 6, 11)).astype(np.float32)
    h, w = 6, 11
    ys, xs = np.meshgrid(np.arange(h, dtype=np.float32), np.arange(w, dtype=np.float32), indexing="ij")
    gx = 2 * (xs[None] - disp) / (w - 1) - 1
    gy = np.broadcast_to(2 * ys[None] / (h - 1) - 1, gx.shape)
    ref = F.grid_sample(t(feat), t(np.stack([gx, gy], -1).astype(np.float32)), align_corners=True)
    ours = ops.warp_rows(jnp.asarray(feat.transpose(0, 2, 3, 1)), jnp.asarray(disp))
    assert np.abs(np.asarray(ours) - to_nhwc(ref)).max() < 1e-5
