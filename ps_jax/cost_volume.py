"""The combined cost volume as one object.

`build_cost_volume` (called inside the parent module's compact scope, so its layers
are the checkpoint's top-level `hourglass` and `classifier`) makes the group-wise
correlation, filters it into the geometry encoding volume (GEV), regresses the initial
disparity and adds the all-pairs correlation (APC); the returned `CostVolume` owns the
pyramids, its channel count and `lookup(disp)`. Change the volume here and nothing
else moves.

Volumes are `[B,D,h,w,C]` (NDHWC); the lookup pyramids are `[B,h,w,G,D]` and
`[B,h,w,W]` so that sampling runs along the last axis.
"""
from __future__ import annotations

from typing import Sequence

import flax.linen as nn
import flax.struct
import jax
import jax.numpy as jnp

from . import ops
from .layers import BasicConv, Conv


@flax.struct.dataclass
class CostVolume:
    """The combined volume, built once per pair; a pytree, so it crosses `jit`/`scan`.

    gev_pyr: [`[B,h,w,G,D/2^i]`], apc_pyr: [`[B,h,w,W/2^i]`], i = 0..levels-1.
    The full-resolution volumes and the regression are kept for inspection.
    """

    gev_pyr: list
    apc_pyr: list
    gwc: jax.Array  # `[B,D,h,w,G]`
    gev: jax.Array  # `[B,D,h,w,G]`
    cost_logits: jax.Array  # `[B,D,h,w]`
    init_disp: jax.Array  # `[B,h,w]` 1/4-res px
    apc: jax.Array  # `[B,h,w,W]`
    radius: int = flax.struct.field(pytree_node=False, default=4)
    mode: str = flax.struct.field(pytree_node=False, default="gather")

    @staticmethod
    def channels(groups: int, radius: int, levels: int) -> int:
        """Channels of one lookup: (G GEV taps + 1 APC tap) x (2r+1) offsets x levels."""
        return (groups + 1) * (2 * radius + 1) * levels

    @property
    def num_channels(self) -> int:
        return self.channels(self.gev_pyr[0].shape[3], self.radius, len(self.gev_pyr))

    def lookup(self, disp):
        """disp `[B,h,w]` (1/4-res px) -> `[B,h,w,num_channels]`."""
        return lookup(self.gev_pyr, self.apc_pyr, disp, self.radius, self.mode)


def build_cost_volume(match_left, match_right, left_feats: Sequence, num_disp: int, groups: int,
                      levels: int, radius: int, mode: str = "gather") -> CostVolume:
    """Matching features `[B,h,w,C]` and the left features [f4..f32] -> `CostVolume`.
    Must run inside a Linen module's compact method (it creates `hourglass` and
    `classifier` there)."""
    gwc = gwc_volume(match_left, match_right, num_disp, groups)
    gev = Hourglass(groups, name="hourglass")(gwc, left_feats)
    cost = Conv(1, 3, padding=1, use_bias=False, ndim=3, name="classifier")(gev)[..., 0]
    apc = all_pairs_correlation(match_left, match_right)
    gev_pyr, apc_pyr = build_pyramids(gev, apc, levels)
    return CostVolume(gev_pyr=gev_pyr, apc_pyr=apc_pyr, gwc=gwc, gev=gev, cost_logits=cost,
                      init_disp=disparity_regression(cost), apc=apc, radius=radius, mode=mode)


def gwc_volume(left, right, num_disp: int, groups: int):
    """Group-wise correlation. left/right `[B,h,w,C]` -> `[B,D,h,w,G]`.

    Slot d at column x is the mean over each group's C/G channels of
    left[x] * right[x - d]; zero where x < d.
    """
    b, h, w, c = left.shape
    rp = jnp.pad(right, ((0, 0), (0, 0), (num_disp, 0), (0, 0)))

    def slot(d):
        shifted = jax.lax.dynamic_slice_in_dim(rp, num_disp - d, w, axis=2)
        return jnp.mean((left * shifted).reshape(b, h, w, groups, c // groups), -1)

    vol = jax.vmap(slot, out_axes=1)(jnp.arange(num_disp))
    return vol  # zero padding makes x < d exactly 0


class FeatureAtt(nn.Module):
    """cv `[B,D,h,w,Ccv]` * sigmoid(conv1x1(BasicConv1x1(feat)))[:, None]."""

    @nn.compact
    def __call__(self, cv, feat):
        a = BasicConv(feat.shape[-1] // 2, 1, 1, 0, name="feat_att_0")(feat)
        a = Conv(cv.shape[-1], 1, name="feat_att_1")(a)
        return jax.nn.sigmoid(a)[:, None].astype(cv.dtype) * cv


class Hourglass(nn.Module):
    """gwc volume `[B,D,h,w,G]` and the left features [f4, f8, f16, f32] -> the
    geometry encoding volume `[B,D,h,w,G]`."""

    groups: int

    @nn.compact
    def __call__(self, x, feats: Sequence):
        g = self.groups

        def bc(c, name, k=3, s=1, p=1):
            return BasicConv(c, k, s, p, ndim=3, name=name)

        def up(c, name):
            return BasicConv(c, 4, 2, 1, ndim=3, deconv=True, name=name)

        f4, f8, f16, f32 = feats
        x = bc(g, "corr_stem")(x)
        x = FeatureAtt(name="feature_att_4")(x, f4)
        c1 = bc(2 * g, "conv1_1")(bc(2 * g, "conv1_0", s=2)(x))
        c1 = FeatureAtt(name="feature_att_8")(c1, f8)
        c2 = bc(4 * g, "conv2_1")(bc(4 * g, "conv2_0", s=2)(c1))
        c2 = FeatureAtt(name="feature_att_16")(c2, f16)
        c3 = bc(6 * g, "conv3_1")(bc(6 * g, "conv3_0", s=2)(c2))
        c3 = FeatureAtt(name="feature_att_32")(c3, f32)
        c2 = jnp.concatenate([up(4 * g, "conv3_up")(c3), c2], -1)
        c2 = bc(4 * g, "agg_0_2")(bc(4 * g, "agg_0_1")(bc(4 * g, "agg_0_0", 1, 1, 0)(c2)))
        c2 = FeatureAtt(name="feature_att_up_16")(c2, f16)
        c1 = jnp.concatenate([up(2 * g, "conv2_up")(c2), c1], -1)
        c1 = bc(2 * g, "agg_1_2")(bc(2 * g, "agg_1_1")(bc(2 * g, "agg_1_0", 1, 1, 0)(c1)))
        c1 = FeatureAtt(name="feature_att_up_8")(c1, f8)
        return up(g, "conv1_up")(c1)


def disparity_regression(logits):
    """`[B,D,h,w]` cost -> expected disparity `[B,h,w]` (1/4-res pixels)."""
    p = jax.nn.softmax(ops.at_least_f32(logits), axis=1)
    d = jnp.arange(logits.shape[1], dtype=p.dtype)
    return jnp.einsum("bdhw,d->bhw", p, d, precision=ops.HIGHEST)


def all_pairs_correlation(left, right):
    """left/right `[B,h,w,C]` -> `[B,h,w(x1),w(x2)]`, the plain dot product over C."""
    return jnp.einsum("bhxc,bhyc->bhxy", ops.at_least_f32(left), ops.at_least_f32(right),
                      precision=ops.HIGHEST)


def build_pyramids(gev, apc, levels: int):
    """gev `[B,D,h,w,G]`, apc `[B,h,w,W]` -> lists of `[B,h,w,G,D/2^i]` and `[B,h,w,W/2^i]`."""
    g = [jnp.transpose(ops.at_least_f32(gev), (0, 2, 3, 4, 1))]
    a = [apc]
    for _ in range(1, levels):
        g.append(ops.avg_pool_pairs(g[-1], axis=4))
        a.append(ops.avg_pool_pairs(a[-1], axis=3))
    return g, a


def lookup(gev_pyr, apc_pyr, disp, radius: int, mode: str = "gather"):
    """Sample the combined volume around `disp` `[B,h,w]` -> `[B,h,w,(G+1)(2r+1)L]`.

    Level i samples the GEV at d/2^i + dx and the APC at x/2^i - d/2^i + dx,
    dx = -r..r (not scaled per level). Channels: [GEV0 (g-major), APC0, GEV1, APC1, ...].
    """
    b, h, w = disp.shape
    d = ops.at_least_f32(disp)[..., None]
    dx = jnp.arange(-radius, radius + 1, dtype=d.dtype)
    xs = jnp.arange(w, dtype=d.dtype)[None, None, :, None]
    out = []
    for i, (gv, ap) in enumerate(zip(gev_pyr, apc_pyr)):
        s = float(2 ** i)
        c_gev = ops.grid_sample_coord(dx + d / s, gv.shape[-1])  # [B,h,w,K]
        out.append(ops.sample_linear_zeros(gv, c_gev[:, :, :, None, :], mode).reshape(b, h, w, -1))
        c_apc = ops.grid_sample_coord(xs / s - d / s + dx, ap.shape[-1])
        out.append(ops.sample_linear_zeros(ap, c_apc, mode))
    return jnp.concatenate(out, -1)
