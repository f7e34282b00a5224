"""Torch-exact building blocks in NHWC (volumes NDHWC).

Each function reproduces one PyTorch operation of the original model to float32
rounding; the recipes are the ones measured in the porting notes (explicit padding,
two-tap align-corners interpolation, zero-padded 1-D linear sampling, ...).
"""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from . import winograd as winograd_form

HIGHEST = lax.Precision.HIGHEST


def at_least_f32(x):
    """Upcast to float32 for the float32 islands (norms, softmax, median, lookup);
    float64 stays float64 so that the whole model can run in float64 (gradient checks)."""
    return x.astype(jnp.promote_types(x.dtype, jnp.float32))
_DN2 = ("NHWC", "HWIO", "NHWC")


def _pairs(p, n):
    if isinstance(p, int):
        return [(p, p)] * n
    return [tuple(q) if not isinstance(q, int) else (q, q) for q in p]


def accumulation(x):
    """`preferred_element_type` of a product with operand `x`: float32 accumulation
    for low-precision (bfloat16) operands, the result then rounded back to x's dtype;
    None for float32 and float64, which leaves those programs exactly as they were."""
    return None if jnp.finfo(x.dtype).bits >= 32 else jnp.float32


def einsum(spec, a, b):
    """jnp.einsum in a's dtype, accumulating in float32 for bfloat16 operands."""
    return jnp.einsum(spec, a, b, preferred_element_type=accumulation(a)).astype(a.dtype)


def conv2d(x, kernel, stride=1, padding=0, dilation=1, winograd: bool = False):
    """2-D convolution. x `[B,H,W,C]`, kernel `[kh,kw,C,O]` -> `[B,H',W',O]`.

    Padding is explicit (torch semantics), never 'SAME'. `winograd`: a 3x3 stride-1
    padding-1 convolution of a shape `winograd.plan` takes runs as Winograd's products
    when lowered for the CPU.
    """
    s = (stride, stride) if isinstance(stride, int) else tuple(stride)
    kernel = kernel.astype(x.dtype)
    if kernel.shape[0] == kernel.shape[1] == 1 and s == (1, 1) and padding == 0:
        return einsum("bhwc,co->bhwo", x, kernel[0, 0])
    def direct(x, kernel):
        return lax.conv_general_dilated(
            x, kernel, s, _pairs(padding, 2), rhs_dilation=(dilation, dilation),
            dimension_numbers=_DN2, preferred_element_type=accumulation(x)).astype(x.dtype)

    form = _tap_form(x, kernel) if s == (1, 1) and dilation == 1 else None
    if form is not None:  # one input or one output channel: XLA:CPU's conv is slow there
        return lax.platform_dependent(x, kernel, cpu=functools.partial(form, padding=_pairs(padding, 2)),
                                      default=direct)
    if winograd and s == (1, 1) and dilation == 1 and _pairs(padding, 2) == [(1, 1), (1, 1)]:
        block = winograd_form.plan(x.shape, kernel.shape, x.dtype)
        if block is not None:  # wide 3x3 convolutions on the CPU: 16 products per tile, not 36
            # per platform at lowering: an artefact exported for a GPU keeps its convolution
            return lax.platform_dependent(x, kernel, cpu=functools.partial(winograd_form.conv3x3, block=block),
                                          default=direct)
    return direct(x, kernel)


TAP_BYTES = 4 * 2 ** 20  # the output-tap form's products per batch chunk: in cache (16 MB: 2.4x slower)


def _tap_form(x, kernel):
    """The stride-1 float32 convolutions computed as taps: one input channel (the prompt
    encoders' 7x7 on a disparity map; XLA's conv 1.0 ms, the taps 0.6 ms at 64x128 -> 32)
    or one output channel (the disparity head, the hourglass classifier; 0.5 -> 0.2 ms at
    64x128 from 64 channels; the classifier 12.9 -> 5.8 ms for 48 x 64x128 x 24, 42 -> 20 ms
    for 72 x 96x192 x 24)."""
    if x.dtype != jnp.float32 or kernel.shape[0] * kernel.shape[1] == 1:
        return None
    if kernel.shape[2] == 1 and kernel.shape[-1] > 1:
        return _input_taps
    if kernel.shape[-1] == 1 and kernel.shape[2] > 1:
        return _output_taps
    return None


def _input_taps(x, kernel, padding):
    """x `[B,H,W,1]`: the sum over taps of the shifted image times the tap's `[O]` weights."""
    kh, kw = kernel.shape[:2]
    xp = jnp.pad(x, ((0, 0),) + tuple(padding) + ((0, 0),))
    h, w = xp.shape[1] - kh + 1, xp.shape[2] - kw + 1
    out = None
    for i in range(kh):
        for j in range(kw):
            t = xp[:, i:i + h, j:j + w] * kernel[i, j, 0]
            out = t if out is None else out + t
    return out


def _output_taps(x, kernel, padding):
    """kernel `[kh,kw,C,1]`: one product of x with the taps' `[C, kh*kw]` weights, then the
    sum of the taps' maps shifted into place; in batch chunks whose maps stay in cache."""
    kh, kw, c, _ = kernel.shape
    k = kernel.reshape(kh * kw, c).T

    def chunk(xc):
        z = jnp.einsum("bhwc,ct->bhwt", xc, k, precision=HIGHEST)
        zp = jnp.pad(z, ((0, 0),) + tuple(padding) + ((0, 0),))
        h, w = zp.shape[1] - kh + 1, zp.shape[2] - kw + 1
        out = None
        for i in range(kh):
            for j in range(kw):
                t = zp[:, i:i + h, j:j + w, i * kw + j]
                out = t if out is None else out + t
        return out[..., None]

    b = x.shape[0]
    per_image = x.shape[1] * x.shape[2] * kh * kw * 4
    n = max(d for d in range(1, b + 1) if b % d == 0 and (d == 1 or d * per_image <= TAP_BYTES))
    if n == b:
        return chunk(x)
    out = lax.map(chunk, x.reshape((b // n, n) + x.shape[1:]))
    return out.reshape((b,) + out.shape[2:])


def conv3d(x, kernel, stride=1, padding=0):
    """3-D convolution. x `[B,D,H,W,C]`, kernel `[kd,kh,kw,C,O]` -> `[B,D',H',W',O]`.

    XLA's CPU 3-D convolution is slow, so the depth taps are folded into channels
    and the whole thing runs as one 2-D convolution over B*D' images.
    """
    kd, kh, kw, c, o = kernel.shape
    b, d = x.shape[:2]
    kernel = kernel.astype(x.dtype)
    if kd == kh == kw == 1 and stride == 1:
        return einsum("bdhwc,co->bdhwo", x, kernel[0, 0, 0])
    if padding:
        x = jnp.pad(x, ((0, 0), (padding, padding), (0, 0), (0, 0), (0, 0)))
    d_out = (x.shape[1] - kd) // stride + 1
    taps = [x[:, t: t + stride * (d_out - 1) + 1: stride] for t in range(kd)]
    xf = jnp.concatenate(taps, axis=-1) if kd > 1 else taps[0]
    xf = xf.reshape((b * d_out,) + xf.shape[2:])
    kf = kernel.transpose(1, 2, 0, 3, 4).reshape(kh, kw, kd * c, o)
    y = conv2d(xf, kf, stride, padding)
    return y.reshape((b, d_out) + y.shape[1:])


def conv_transpose2d(x, kernel, stride, padding=0, output_padding=0):
    """ConvTranspose2d. x `[B,H,W,I]`, kernel `[kh,kw,I,O]` (torch `[I,O,kh,kw]`
    transposed (2,3,0,1)) -> `[B,(H-1)s-2p+k+op, ...,O]`."""
    kh, kw, i, o = kernel.shape
    kernel = kernel.astype(x.dtype)
    if kh == kw == stride and padding == 0 and output_padding == 0:
        # Kernel == stride: every output pixel sees exactly one input pixel.
        b, h, w, _ = x.shape
        y = einsum("bhwi,yxio->bhywxo", x, kernel)
        return y.reshape(b, h * kh, w * kw, o)
    pads = [(k - 1 - padding, k - 1 - padding + output_padding) for k in (kh, kw)]
    return lax.conv_transpose(
        x, jnp.swapaxes(kernel, -1, -2), (stride, stride), pads,
        dimension_numbers=_DN2, transpose_kernel=True,
        preferred_element_type=accumulation(x)).astype(x.dtype)


# Per axis, a k4 s2 p1 transposed conv is two 2-tap convolutions (even/odd outputs);
# _PHASE_TAPS[a][t] is the kernel index used by tap t of phase a.
_PHASE_TAPS = ((3, 1), (2, 0))


def conv_transpose3d_k4s2p1(x, kernel):
    """ConvTranspose3d(k=4, s=2, p=1). x `[B,D,H,W,I]`, kernel `[4,4,4,I,O]` ->
    `[B,2D,2H,2W,O]`.

    XLA's transposed 3-D convolution is pathologically slow; this is the exact
    sub-pixel form: one 2x2x2 convolution producing all 8 output phases at once.
    """
    b, d, h, w, i = x.shape
    o = kernel.shape[-1]
    kernel = kernel.astype(x.dtype)
    idx = np.array(_PHASE_TAPS)  # [phase, tap] -> kernel index
    # kd[td,ad,th,ah,tw,aw,I,O] = kernel[idx[ad,td], idx[ah,th], idx[aw,tw]]
    kd = kernel[idx.T][:, :, idx.T][:, :, :, :, idx.T]  # [td,ad,th,ah,tw,aw,I,O]
    k8 = kd.transpose(0, 2, 4, 6, 1, 3, 5, 7).reshape(2, 2, 2, i, 8 * o)
    xp = jnp.pad(x, ((0, 0), (1, 1), (1, 1), (1, 1), (0, 0)))
    y = conv3d(xp, k8)  # [B, D+1, H+1, W+1, 8*O]
    y = y.reshape(b, d + 1, h + 1, w + 1, 2, 2, 2, o)
    phases = []
    for ad in (0, 1):
        for ah in (0, 1):
            for aw in (0, 1):
                phases.append(y[:, ad:ad + d, ah:ah + h, aw:aw + w, ad, ah, aw])
    out = jnp.stack(phases, axis=4).reshape(b, d, h, w, 2, 2, 2, o)
    out = out.transpose(0, 1, 4, 2, 5, 3, 6, 7)
    return out.reshape(b, 2 * d, 2 * h, 2 * w, o)


def _spatial_mean(x):
    """Mean over axes 1..-2 (keepdims) with one compensation step: the float32 sum is
    corrected by the mean of the residuals, close to torch's double accumulation."""
    axes = tuple(range(1, x.ndim - 1))
    m = jnp.mean(x, axis=axes, keepdims=True)
    return m + jnp.mean(x - m, axis=axes, keepdims=True)


def instance_norm(x, eps=1e-5):
    """InstanceNorm (affine=False, no running stats): per sample and channel over all
    spatial axes, biased variance, in float32.

    Like torch's CPU kernel: accurate statistics, then y = x * a + b with
    a = 1/sqrt(var + eps), b = -mean * a.
    """
    xf = at_least_f32(x)
    mean = _spatial_mean(xf)
    var = _spatial_mean(jnp.square(xf - mean))
    a = lax.rsqrt(var + eps)
    b = -mean * a
    return (xf * a + b).astype(x.dtype)


def leaky_relu(x):
    return jnp.where(x >= 0, x, 0.01 * x)


@functools.lru_cache(maxsize=None)
def _linear_ac_taps(n_out: int, n_in: int):
    """Bilinear align_corners=True taps along one axis, torch's float32 math:
    (i0, i1 `[n_out]` int, l0, l1 `[n_out]` float32), out[o] = l0 in[i0] + l1 in[i1]."""
    if n_in == 1 or n_out == 1:
        zero = np.zeros(n_out, np.int32)
        return zero, zero, np.ones(n_out, np.float32), np.zeros(n_out, np.float32)
    scale = np.float32((n_in - 1) / (n_out - 1))
    src = scale * np.arange(n_out, dtype=np.float32)
    # int32 indices: the same gather whether or not x64 is on
    i0 = np.minimum(np.floor(src).astype(np.int32), n_in - 1)
    i1 = np.minimum(i0 + 1, n_in - 1).astype(np.int32)
    l1 = (src - i0.astype(np.float32)).astype(np.float32)
    return i0, i1, np.float32(1) - l1, l1


def _linear_ac_matrix(n_out: int, n_in: int) -> np.ndarray:
    """`[n_out, n_in]` bilinear weights with align_corners=True, torch's float32 math."""
    i0, i1, l0, l1 = _linear_ac_taps(n_out, n_in)
    m = np.zeros((n_out, n_in), np.float32)
    rows = np.arange(n_out)
    np.add.at(m, (rows, i0), l0)
    np.add.at(m, (rows, i1), l1)
    return m


def _resize_matrix(x, out_h: int, out_w: int):
    mh = jnp.asarray(_linear_ac_matrix(out_h, x.shape[1]), x.dtype)
    mw = jnp.asarray(_linear_ac_matrix(out_w, x.shape[2]), x.dtype)
    y = jnp.einsum("oh,bhwc->bowc", mh, x, precision=HIGHEST)
    return jnp.einsum("pw,bowc->bopc", mw, y, precision=HIGHEST)


@functools.partial(jax.custom_jvp, nondiff_argnums=(1, 2))
def _resize_taps(x, out_h: int, out_w: int):
    """Two taps per axis, along W inside and H outside as torch's kernel sums them:
    10-20x faster on CPU than the matrix form, which was as slow as a 3x3 convolution
    of the same map."""
    a0, a1, p0, p1 = _linear_ac_taps(out_h, x.shape[1])
    b0, b1, q0, q1 = _linear_ac_taps(out_w, x.shape[2])
    q0, q1 = jnp.asarray(q0, x.dtype)[:, None], jnp.asarray(q1, x.dtype)[:, None]

    def along_w(rows):
        return rows[:, :, b0] * q0 + rows[:, :, b1] * q1

    p0, p1 = jnp.asarray(p0, x.dtype)[:, None, None], jnp.asarray(p1, x.dtype)[:, None, None]
    return p0 * along_w(x[:, a0]) + p1 * along_w(x[:, a1])


@_resize_taps.defjvp
def _resize_taps_jvp(out_h, out_w, primals, tangents):
    # The same linear map; as matrices its transpose (the backward pass) is two
    # matmuls instead of the gathers' slow scatter-adds.
    (x,), (t,) = primals, tangents
    return _resize_taps(x, out_h, out_w), _resize_matrix(t, out_h, out_w)


def resize_bilinear_ac(x, out_h: int, out_w: int):
    """Bilinear resize with align_corners=True. x `[B,H,W,C]` -> `[B,out_h,out_w,C]`."""
    h, w = x.shape[1:3]
    if (h, w) == (out_h, out_w):
        return x
    dt = x.dtype
    x = at_least_f32(x)  # bfloat16 interpolation weights would keep 3 digits
    return _resize_taps(x, out_h, out_w).astype(dt)


def _cubic(t, a=-0.75):
    t = np.abs(t)
    return np.where(t <= 1, ((a + 2) * t - (a + 3)) * t * t + 1,
                    np.where(t < 2, ((a * t - 5 * a) * t + 8 * a) * t - 4 * a, 0.0))


@functools.lru_cache(maxsize=None)
def bicubic_matrix(n_out: int, n_in: int, scale_factor: float) -> np.ndarray:
    """`[n_out, n_in]` weights of torch's bicubic interpolate (A=-0.75, taps clamped
    to the border, align_corners=False) sampling at the GIVEN scale factor:
    src = (dst + 0.5) / scale_factor - 0.5."""
    inv = np.float32(1.0 / scale_factor)
    src = inv * (np.arange(n_out, dtype=np.float32) + np.float32(0.5)) - np.float32(0.5)
    i0 = np.floor(src)
    t = (src - i0).astype(np.float64)
    m = np.zeros((n_out, n_in), np.float64)
    rows = np.arange(n_out)
    for k in range(-1, 3):
        idx = np.clip(i0.astype(np.int64) + k, 0, n_in - 1)
        np.add.at(m, (rows, idx), _cubic(t - k))
    return m.astype(np.float32)


def avg_pool_3s2p1(x):
    """avg_pool2d(kernel 3, stride 2, padding 1, count_include_pad=True). `[B,H,W,C]`."""
    s = lax.reduce_window(x, 0.0, lax.add, (1, 3, 3, 1), (1, 2, 2, 1),
                          ((0, 0), (1, 1), (1, 1), (0, 0)))
    return s / 9.0


def avg_pool_pairs(x, axis):
    """avg_pool by 2 along `axis` (odd lengths drop the last element, as torch)."""
    n = x.shape[axis] // 2
    x = lax.slice_in_dim(x, 0, 2 * n, axis=axis)
    shape = x.shape[:axis] + (n, 2) + x.shape[axis + 1:]
    return jnp.mean(x.reshape(shape), axis=axis + 1)


def grid_sample_coord(c, size: int):
    """The pixel coordinate grid_sample(align_corners=True) actually samples at,
    after the original's normalize (2c/(L-1)-1) and torch's unnormalize."""
    if size == 1:
        return jnp.zeros_like(c)
    n = 2 * c / (size - 1) - 1
    return (n + 1) / 2 * (size - 1)


def sample_linear_zeros(values, coords, mode="gather"):
    """1-D linear interpolation along the last axis with zero padding.

    values `[..., L]`, coords `[..., K]` (pixel units, broadcastable leading axes)
    -> `[..., K]`. Taps outside [0, L-1] contribute zero (grid_sample 'zeros').
    """
    length = values.shape[-1]
    if mode == "tent":
        # Matmul form: weights max(0, 1-|c-j|); avoids gathers (slow on TPU).
        j = jnp.arange(length, dtype=coords.dtype)
        wts = jnp.maximum(0.0, 1.0 - jnp.abs(coords[..., None] - j))
        return jnp.einsum("...kl,...l->...k", wts, values, precision=HIGHEST)
    x0f = jnp.floor(coords)
    w1 = coords - x0f
    w0 = (x0f + 1) - coords
    x0 = x0f.astype(jnp.int32)
    x1 = x0 + 1
    lead = jnp.broadcast_shapes(values.shape[:-1], coords.shape[:-1])
    v = jnp.broadcast_to(values, lead + (length,))

    def tap(ix):
        ok = (ix >= 0) & (ix <= length - 1)
        g = jnp.take_along_axis(v, jnp.broadcast_to(jnp.clip(ix, 0, length - 1), lead + ix.shape[-1:]), axis=-1)
        return jnp.where(ok, g, 0.0)

    return tap(x0) * w0 + tap(x1) * w1


def warp_rows(feat, disp):
    """Sample `feat` at (x - disp, y) with bilinear, zero padding, align_corners=True.

    feat `[B,H,W,C]`, disp `[B,H,W]` -> `[B,H,W,C]`. Rows are exact, so this is a
    per-row 1-D interpolation.
    """
    b, h, w, c = feat.shape
    xs = jnp.arange(w, dtype=jnp.float32)
    cx = grid_sample_coord(xs[None, None, :] - disp, w)  # [B,H,W]
    x0f = jnp.floor(cx)
    w1 = cx - x0f
    w0 = (x0f + 1) - cx
    x0 = x0f.astype(jnp.int32)

    def tap(ix):
        ok = (ix >= 0) & (ix <= w - 1)
        g = jnp.take_along_axis(feat, jnp.clip(ix, 0, w - 1)[..., None], axis=2)
        return jnp.where(ok[..., None], g, 0.0)

    return (tap(x0) * w0[..., None] + tap(x0 + 1) * w1[..., None]).astype(feat.dtype)


def unfold3x3(x):
    """F.unfold(kernel 3, padding 1) of a one-channel map. `[B,H,W]` -> `[B,H,W,9]`,
    neighbour k = ky*3 + kx, zero padded."""
    h, w = x.shape[1:]
    xp = jnp.pad(x, ((0, 0), (1, 1), (1, 1)))
    return jnp.stack([xp[:, ky:ky + h, kx:kx + w] for ky in range(3) for kx in range(3)], -1)


def _sortable_keys(x):
    """Unsigned integer keys ordered as the floats `x` are, NaN (either sign) last."""
    bits = jnp.finfo(x.dtype).bits
    ut = jnp.uint32 if bits == 32 else jnp.uint64
    u = lax.bitcast_convert_type(jnp.where(x == 0, jnp.zeros_like(x), x), ut)  # -0 ties +0, as in a sort
    top = ut(1 << (bits - 1))
    key = jnp.where(u >= top, ~u, u | top)  # negatives reversed below the positives
    return jnp.where(jnp.isnan(x), ~ut(0), key), ut, bits


def _kth_smallest_key(keys, k, ut, bits):
    """Per row of keys `[B,N]`, the k-th smallest (0-based, k `[B]`): the largest t
    with #(keys < t) <= k, built bit by bit (one count over the row per bit)."""
    ans = jnp.zeros(keys.shape[:1], ut)
    for b in range(bits - 1, -1, -1):  # unrolled: no while loop in the traced program
        t = ans | ut(1 << b)
        below = jnp.sum(keys < t[:, None], axis=1)
        ans = jnp.where(below <= k, t, ans)
    return ans


def nanmedian_rows(flat):
    """jnp.nanquantile(flat, 0.5, axis=1) (linear interpolation, NaN ignored) of
    `[B,N]` without a sort: the two middle order statistics by a bitwise search
    over the floats' order-preserving integer keys (XLA:CPU sorts 18k values in 4 ms,
    once per iteration); the same values and the same arithmetic, so the same result
    bit for bit, and the gradient reaches the selected elements as the sort's does."""
    keys, ut, bits = _sortable_keys(flat)
    count = jnp.sum(~jnp.isnan(flat), axis=1).astype(flat.dtype)
    q = 0.5 * (count - 1)
    low, high = jnp.floor(q), jnp.ceil(q)
    high_weight = q - low
    low_weight = 1 - high_weight
    low_i = jnp.maximum(0, jnp.minimum(low, count - 1)).astype(jnp.int32)
    high_i = jnp.maximum(0, jnp.minimum(high, count - 1)).astype(jnp.int32)
    low_key = _kth_smallest_key(keys, low_i, ut, bits)
    # The next order statistic is the same value while ties remain, else the next key.
    ties = jnp.sum(keys <= low_key[:, None], axis=1) > high_i
    above = jnp.where(keys > low_key[:, None], keys, ~ut(0))
    high_key = jnp.where(ties, low_key, jnp.min(above, axis=1))

    def value(key, k):
        # A stable sort puts the (k - #below)-th of the equal keys, in row order, at k.
        equal = keys == key[:, None]
        nth = k - jnp.sum(keys < key[:, None], axis=1)
        idx = jnp.argmax(jnp.cumsum(equal, axis=1, dtype=jnp.int32) == (nth + 1)[:, None], axis=1)
        return jnp.take_along_axis(flat, idx[:, None], axis=1)[:, 0]

    return value(low_key, low_i) * low_weight + value(high_key, high_i) * high_weight


def normalize_disparity(x):
    """Median / mean-absolute-deviation normalisation of `[B,H,W]` in float32.

    Returns (normalised, scale [B], shift [B]). shift is the linear-interpolated
    median (torch.nanquantile(.,0.5)); scale = mean |x - shift|. Where the map is
    constant (scale 0) the original divides 0 by 0 (all-NaN output); here the
    division uses 1 instead, giving normalised zeros, and every other case is
    unchanged.
    """
    xf = at_least_f32(x)
    flat = xf.reshape(xf.shape[0], -1)
    shift = nanmedian_rows(flat)
    shift = jnp.nan_to_num(shift, nan=0.0)
    scale = jnp.nanmean(jnp.abs(flat - shift[:, None]), axis=1)
    scale = jnp.nan_to_num(scale, nan=1.0)
    safe = jnp.where(scale > 0, scale, 1.0)
    return (xf - shift[:, None, None]) / safe[:, None, None], scale, shift
