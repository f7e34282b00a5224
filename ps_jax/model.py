"""The PromptStereo forward pass.

`Encoder` (a Linen module) computes everything that runs once per pair; the
refinement is `jax.lax.scan` over `UpdateBlock` applied functionally, so the whole
model is `forward(params, cfg, left, right, iters)`: plain param dicts in,
arrays out.
"""
from __future__ import annotations

from typing import Any, Dict

import flax.linen as nn
import jax
import jax.numpy as jnp

from . import ops
from .config import PromptStereoConfig
from .cost_volume import (Hourglass, all_pairs_correlation, build_pyramids, disparity_regression,
                          gwc_volume, lookup)
from .dpt import DPTHead
from .features import FeatTransfer, conv_head, spx_branch, stem
from .fusion import affine_invariant_fusion, fmap_sampler
from .layers import Conv
from .pru import UpdateBlock
from .upsample import context_upsample, convex_upsample
from .vit import DinoVisionTransformer

_MEAN = (0.485, 0.456, 0.406)
_STD = (0.229, 0.224, 0.225)


def normalize_image(img):
    """`[B,H,W,3]` RGB 0..255 -> (full-res copy for the CNN stem, 14/16-resized copy
    for DINOv2), both ImageNet-normalised. The resize (bilinear, align_corners=True)
    runs on the raw 0..255 values."""
    h, w = img.shape[1:3]
    small = ops.resize_bilinear_ac(img, h * 7 // 8, w * 7 // 8)
    mean = jnp.asarray(_MEAN, jnp.float32)
    std = jnp.asarray(_STD, jnp.float32)
    return (img / 255.0 - mean) / std, (small / 255.0 - mean) / std


class FNet(nn.Module):
    """DINOv2 + frozen mono DPT head + trainable stereo DPT head + feature transfer."""

    cfg: PromptStereoConfig

    @nn.compact
    def __call__(self, vit_in, batch: int):
        cfg = self.cfg
        maps, cls = DinoVisionTransformer(cfg.vit, name="pretrained")(vit_in)
        maps = [jax.lax.stop_gradient(m) for m in maps]  # frozen backbone (no_grad upstream)
        mono_ctx, mono_depth = DPTHead(cfg.features, cfg.out_channels, name="mono_head")(
            [m[:batch] for m in maps], mono=True)
        mono_ctx, mono_depth = jax.lax.stop_gradient((mono_ctx, mono_depth))
        paths = DPTHead(cfg.features, cfg.out_channels, name="stereo_head")(maps, mono=False)
        feats = FeatTransfer(cfg.feat_dim, name="feat_transfer")(paths)
        return dict(vit_layers=maps, vit_cls=cls, mono_ctx=mono_ctx, mono_depth=mono_depth,
                    dpt_stereo=paths, feats=feats)


class Encoder(nn.Module):
    """Everything before the iterations. left/right `[B,H,W,3]` RGB 0..255 with H, W
    multiples of 32 -> a dict of named stages (disparities in 1/4-res px)."""

    cfg: PromptStereoConfig

    @nn.compact
    def __call__(self, left, right, train: bool = False):
        cfg = self.cfg
        dt = jnp.dtype(cfg.dtype)
        b = left.shape[0]
        stem_l, vit_l = normalize_image(left.astype(jnp.float32))
        stem_r, vit_r = normalize_image(right.astype(jnp.float32))
        vit_in = jnp.concatenate([vit_l, vit_r], 0).astype(dt)
        out = FNet(cfg, name="fnet")(vit_in, b)
        feats = out["feats"]
        stems = stem(jnp.concatenate([stem_l, stem_r], 0).astype(dt), cfg.stem_dim)
        match = conv_head(jnp.concatenate([feats[0], stems[1]], -1), cfg.feat_dim[0], "desc")
        match_l, match_r = match[:b], match[b:]
        left_feats = [f[:b] for f in feats]

        gwc = gwc_volume(match_l, match_r, cfg.num_disp, cfg.gwc_group)
        gev = Hourglass(cfg.gwc_group, name="hourglass")(gwc, left_feats)
        cost = Conv(1, 3, padding=1, use_bias=False, ndim=3, name="classifier")(gev)[..., 0]
        init_disp = disparity_regression(cost)

        ctx = [conv_head(jnp.concatenate([feats[i], stems[i + 1]], -1), cfg.features, f"cnet_{i}")
               for i in range(4)]
        warped = fmap_sampler([c[b:] for c in ctx], init_disp)
        net = [conv_head(jnp.concatenate([ctx[i][:b], warped[i]], -1), cfg.features, f"hnet_{i}")
               for i in range(4)]
        conf = jax.nn.sigmoid(conv_head(jnp.concatenate([ctx[0][:b], warped[0]], -1), 1, "conf")
                              .astype(jnp.float32))[..., 0]
        disp0, norm_depth, aligned = affine_invariant_fusion(init_disp, out["mono_depth"].astype(jnp.float32), conf)
        out.update(stems=stems, match_left=match_l, match_right=match_r, gwc_volume=gwc, gev=gev,
                   cost_logits=cost, init_disp=init_disp, ctx_stereo=ctx, warped_ctx_right=warped,
                   net_init=net, conf=conf, norm_depth=norm_depth, aligned_depth=aligned,
                   disp_fused=disp0, apc=all_pairs_correlation(match_l, match_r))
        if train or self.is_initializing():
            spx = spx_branch(match_l, stems[0][:b], cfg.stem_dim[0], cfg.stem_dim[1])
            out.update(spx_pred=spx, init_disp_up=context_upsample(4.0 * init_disp, spx))
        return out


def split_params(params):
    """Top-level param dict -> (encoder params, update-block params)."""
    enc = {k: v for k, v in params.items() if k != "update_block"}
    return enc, params["update_block"]


def init_params(cfg: PromptStereoConfig, key, height: int = 64, width: int = 128) -> Dict[str, Any]:
    """Fresh parameters with PyTorch's default initialisation (plain nested dict)."""
    k1, k2 = jax.random.split(key)
    img = jnp.zeros((1, height, width, 3), jnp.float32)
    enc = Encoder(cfg).init(k1, img, img, True)["params"]
    h, w, f = height // 4, width // 4, cfg.features
    net = [jnp.zeros((1, h >> i, w >> i, f)) for i in range(4)]
    z = jnp.zeros((1, h, w))
    ub = UpdateBlock(f, cfg.mask_channels).init(
        k2, net, jnp.zeros((1, h, w, f // 2)), z, z, jnp.zeros((1, h, w, cfg.corr_channels)), mode="init")
    params = dict(enc)
    params["update_block"] = ub["params"]
    return params


def forward(params, cfg: PromptStereoConfig, left, right, iters: int = 32, train: bool = False,
            stop_disp_grad: bool = True, intermediates: bool = False):
    """The whole model. left/right `[B,H,W,3]` RGB 0..255, H and W multiples of 32.

    Test mode returns {"disp": `[B,H,W]` full-res px, "disp_iters": `[iters,B,h,w]`}.
    Training mode adds "init_disp_up" `[B,H,W]` and "disp_up_iters" `[iters,B,H,W]`.
    `stop_disp_grad` reproduces the original's detach of the disparity at the top of
    every iteration; False backpropagates through all iterations.
    """
    enc_p, ub_p = split_params(params)
    e = Encoder(cfg).apply({"params": enc_p}, left, right, train)
    gev_pyr, apc_pyr = build_pyramids(e["gev"], e["apc"], cfg.corr_levels)
    ub = UpdateBlock(cfg.features, cfg.mask_channels)
    norm_depth = e["norm_depth"]
    ctx_mono = ub.apply({"params": ub_p}, None, e["mono_ctx"].astype(jnp.dtype(cfg.dtype)), mode="context")
    dt = jnp.dtype(cfg.dtype)

    def body(carry, _):
        net, disp = carry
        if stop_disp_grad:
            disp = jax.lax.stop_gradient(disp)
        corr = lookup(gev_pyr, apc_pyr, disp, cfg.corr_radius, cfg.lookup)
        net, delta = ub.apply({"params": ub_p}, net, ctx_mono, norm_depth, disp, corr, mode="step_ctx")
        disp = disp + delta
        ys = {"disp": disp, "delta": delta}
        if train:
            mask = ub.apply({"params": ub_p}, net, mode="mask")
            ys["disp_up"] = convex_upsample(disp, mask)
        return (net, disp), ys

    if cfg.remat:
        body = jax.checkpoint(body)
    net0 = [n.astype(dt) for n in e["net_init"]]
    (net, disp), ys = jax.lax.scan(body, (net0, e["disp_fused"]), None, length=iters,
                                    unroll=bool(cfg.unroll))
    out = {"disp_iters": ys["disp"], "delta_iters": ys["delta"]}
    if train:
        out.update(init_disp_up=e["init_disp_up"], disp_up_iters=ys["disp_up"], disp=ys["disp_up"][-1])
    else:
        mask = ub.apply({"params": ub_p}, net, mode="mask")
        out.update(disp=convex_upsample(disp, mask), mask_last=mask)
    if intermediates:
        out["stages"] = e
    return out
