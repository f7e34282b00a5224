"""The PromptStereo forward pass.

`InitialStage` (a Linen module) computes everything that runs once per pair: the
features, the cost volume, the initial disparity with its fusion, and the inputs of
the recurrent unit. The refinement is `recurrent.refine` over the unit that
`build_recurrent_unit(cfg)` names, so the whole model is
`forward(params, cfg, left, right, iters)`: plain param dicts in, arrays out.
"""
from __future__ import annotations

import functools
from typing import Any, Dict, Optional

import flax.linen as nn
import jax
import jax.numpy as jnp

from . import ops
from .config import PromptStereoConfig
from .cost_volume import build_cost_volume
from .dpt import DPTHead
from .features import FeatTransfer, conv_head, spx_branch, stem
from .fusion import affine_invariant_fusion, fmap_sampler
from .init import draw, host_init, seed_words, trace_init
from .recurrent import UnitInputs, build_recurrent_unit, first_step_internals, refine
from .upsample import context_upsample, convex_upsample
from .vit import DinoVisionTransformer, interpolate_pos_embed

_MEAN = (0.485, 0.456, 0.406)
_STD = (0.229, 0.224, 0.225)
UNIT = "update_block"  # the recurrent unit's params (torch prefix `update_block.`)


def normalize_image(img):
    """`[B,H,W,3]` RGB 0..255 -> (full-res copy for the CNN stem, 14/16-resized copy
    for DINOv2), both ImageNet-normalised. The resize (bilinear, align_corners=True)
    runs on the raw 0..255 values."""
    h, w = img.shape[1:3]
    small = ops.resize_bilinear_ac(img, h * 7 // 8, w * 7 // 8)
    mean = jnp.asarray(_MEAN, img.dtype)
    std = jnp.asarray(_STD, img.dtype)
    return (img / 255.0 - mean) / std, (small / 255.0 - mean) / std


def vit_input(cfg: PromptStereoConfig, left, right):
    """DINOv2's input: both views `[B,H,W,3]` RGB 0..255 resized and normalised
    (`normalize_image`), stacked left then right -> `[2B,7H/8,7W/8,3]` in cfg.dtype."""
    small = [normalize_image(ops.at_least_f32(x))[1] for x in (left, right)]
    return jnp.concatenate(small, 0).astype(jnp.dtype(cfg.dtype))


def encode_vit(params, cfg: PromptStereoConfig, left, right):
    """The frozen DINOv2 alone: -> (maps, cls) as `FNet` computes them, for
    `forward(..., vit_out=)` (a separate program can compile with other XLA options)."""
    vit = DinoVisionTransformer(cfg.vit)
    return vit.apply({"params": params["fnet"]["pretrained"]}, vit_input(cfg, left, right))


def refine_levels(cfg: PromptStereoConfig) -> int:
    """Hidden-state levels the recurrent unit takes (the PRU 4, the ConvGRU 3)."""
    return 4 if cfg.recurrent_unit == "pru" else 3


class FNet(nn.Module):
    """DINOv2 + frozen mono DPT head + trainable stereo DPT head + feature transfer."""

    cfg: PromptStereoConfig

    @nn.compact
    def __call__(self, vit_in, batch: int, vit_out=None):
        """vit_out: DINOv2's (maps, cls) of `vit_in` computed elsewhere (`encode_vit`),
        so the backbone can run as a program of its own."""
        cfg = self.cfg
        if vit_out is None:
            vit_out = DinoVisionTransformer(cfg.vit, name="pretrained")(vit_in)
        maps, cls = vit_out
        detach = jax.lax.stop_gradient if cfg.detach_backbone else (lambda x: x)
        maps = [detach(m) for m in maps]  # frozen backbone (no_grad upstream)
        mono_ctx, mono_depth = DPTHead(cfg.features, cfg.out_channels, name="mono_head")(
            [m[:batch] for m in maps], mono=True)
        mono_ctx, mono_depth = detach((mono_ctx, mono_depth))
        paths = DPTHead(cfg.features, cfg.out_channels, name="stereo_head")(maps, mono=False)
        feats = FeatTransfer(cfg.feat_dim, name="feat_transfer")(paths)
        return dict(vit_layers=maps, vit_cls=cls, mono_ctx=mono_ctx, mono_depth=mono_depth,
                    dpt_stereo=paths, feats=feats)


class InitialStage(nn.Module):
    """Everything before the iterations. left/right `[B,H,W,3]` RGB 0..255 with H, W
    multiples of 32 -> a dict of named stages (disparities in 1/4-res px), with
    "volume" (the `CostVolume`), "disp0" (the disparity entering iteration 0) and
    "unit_inputs" (`UnitInputs`).

    `backbone_images` (left, right), default the pair itself, is what the frozen
    branch (DINOv2 and the mono head) sees. That branch is detached (the original
    runs it under no_grad), so no gradient reaches the images through it; a
    finite-difference check of the images' gradients holds it at the unperturbed
    pair with this."""

    cfg: PromptStereoConfig

    @nn.compact
    def __call__(self, left, right, train: bool = False, backbone_images=None, vit_out=None):
        cfg = self.cfg
        dt = jnp.dtype(cfg.dtype)
        b = left.shape[0]
        stem_l, stem_r = (normalize_image(ops.at_least_f32(x))[0] for x in (left, right))
        vit_in = vit_input(cfg, *(backbone_images or (left, right)))
        out = FNet(cfg, name="fnet")(vit_in, b, vit_out)
        feats = out["feats"]
        stem_in = jnp.concatenate([stem_l, stem_r], 0)
        stems = stem(stem_in.astype(dt), cfg.stem_dim)
        match = conv_head(jnp.concatenate([feats[0], stems[1]], -1), cfg.feat_dim[0], "desc")
        match_l, match_r = match[:b], match[b:]
        left_feats = [f[:b] for f in feats]
        volume = build_cost_volume(match_l, match_r, left_feats, cfg.num_disp, cfg.gwc_group,
                                   cfg.corr_levels, cfg.corr_radius, cfg.lookup)
        init_disp = volume.init_disp

        n = refine_levels(cfg)
        ctx = [conv_head(jnp.concatenate([feats[i], stems[i + 1]], -1), cfg.features, f"cnet_{i}")
               for i in range(n)]
        warped = fmap_sampler([c[b:] for c in ctx], init_disp)
        net = [conv_head(jnp.concatenate([ctx[i][:b], warped[i]], -1), cfg.features, f"hnet_{i}")
               for i in range(n)]
        mono_depth = ops.at_least_f32(out["mono_depth"])
        if cfg.fusion == "aif":
            conf = jax.nn.sigmoid(ops.at_least_f32(
                conv_head(jnp.concatenate([ctx[0][:b], warped[0]], -1), 1, "conf")))[..., 0]
            disp0, norm_depth, aligned, scale, shift = affine_invariant_fusion(init_disp, mono_depth, conf)
            out.update(conf=conf, aligned_depth=aligned, disp_fused=disp0, init_scale=scale, init_shift=shift)
        else:  # the initial disparity enters the refinement unfused
            norm_depth = ops.normalize_disparity(mono_depth)[0]
            disp0 = init_disp
        out.update(vit_input=vit_in, stem_input=stem_in, stems=stems, match_left=match_l,
                   match_right=match_r, gwc_volume=volume.gwc, gev=volume.gev,
                   cost_logits=volume.cost_logits, init_disp=init_disp, ctx_stereo=ctx,
                   warped_ctx_right=warped, net_init=net, norm_depth=norm_depth, apc=volume.apc,
                   volume=volume, disp0=disp0,
                   unit_inputs=UnitInputs(net_init=[x.astype(dt) for x in net],
                                          ctx_left=[c[:b].astype(dt) for c in ctx],
                                          mono_ctx=out["mono_ctx"].astype(dt), norm_depth=norm_depth))
        if train or self.is_initializing():
            spx = spx_branch(match_l, stems[0][:b], cfg.stem_dim[0], cfg.stem_dim[1])
            out.update(spx_pred=spx, init_disp_up=context_upsample(4.0 * init_disp, spx))
        return out


def split_params(params):
    """Top-level param dict -> (initial-stage params, recurrent-unit params)."""
    return {k: v for k, v in params.items() if k != UNIT}, params[UNIT]


def _zeros_like(shapes):
    return jax.tree_util.tree_map(lambda s: jnp.zeros(s.shape, s.dtype), shapes)


def flax_init(cfg: PromptStereoConfig, height: int = 64, width: int = 128):
    """-> `rng -> the whole param tree` by Flax's init, to trace (`init.trace_init`)."""
    def init(key):
        k1, k2 = jax.random.split(key)
        img = jnp.zeros((1, height, width, 3), jnp.float32)
        stage_out, variables = InitialStage(cfg).init_with_output(k1, img, img, True)
        params = dict(variables["params"])
        params[UNIT] = _init_unit(cfg, stage_out, k2)  # the stage traced once for both
        return params

    return init


def _init_unit(cfg: PromptStereoConfig, stage_out, key):
    """The recurrent unit's param tree, its inputs shaped as the initial stage's
    outputs `stage_out` (arrays or ShapeDtypeStructs; zeros go in)."""
    corr = jax.eval_shape(lambda v, d: v.lookup(d), stage_out["volume"], stage_out["disp0"])
    unit = build_recurrent_unit(cfg)
    return unit.init(key, _zeros_like(stage_out["unit_inputs"]), _zeros_like(stage_out["disp0"]),
                     _zeros_like(corr))["params"]


def _unit_flax_init(cfg: PromptStereoConfig, height: int, width: int):
    """rng -> the recurrent unit's param tree; its inputs' shapes come from
    `jax.eval_shape` of the initial stage (nothing of the stage is computed)."""
    def init(key):
        img = jax.ShapeDtypeStruct((1, height, width, 3), jnp.float32)
        stage = InitialStage(cfg)
        e = jax.eval_shape(lambda k, a, b: stage.init_with_output(k, a, b)[0], jax.random.PRNGKey(0), img, img)
        return _init_unit(cfg, e, key)

    return init


@functools.lru_cache(maxsize=16)
def _traced_init(cfg: PromptStereoConfig, height: int, width: int):
    return trace_init(flax_init(cfg, height, width))  # (shapes, specs): one trace per config


def param_shapes(cfg: PromptStereoConfig, height: int = 64, width: int = 128):
    """The param tree of `cfg` as ShapeDtypeStructs (traced, nothing computed)."""
    return _traced_init(cfg, height, width)[0]


def init_params(cfg: PromptStereoConfig, key, height: int = 64, width: int = 128) -> Dict[str, Any]:
    """Fresh parameters with PyTorch's default initialisation (plain nested dict of
    float32 arrays), drawn on the host (`ps_jax.init`: a trace, nothing compiled).

    key: an int seed or a concrete PRNG key (not a traced one: call it outside jit).
    """
    seed_words(key)  # a traced key fails before the trace
    return draw(*_traced_init(cfg, height, width), key)


def init_unit_params(cfg: PromptStereoConfig, key, height: int = 64, width: int = 128):
    """The recurrent unit's fresh parameters alone (drawn as `init_params` draws)."""
    return host_init(_unit_flax_init(cfg, height, width), key)


def forward(params, cfg: PromptStereoConfig, left, right, iters=32, train: bool = False,
            stop_disp_grad: bool = True, intermediates: bool = False, tol: Optional[float] = None,
            backbone_images=None, vit_out=None):
    """The whole model. left/right `[B,H,W,3]` RGB 0..255, H and W multiples of 32.

    Test mode returns {"disp": `[B,H,W]` full-res px, "disp_iters": `[iters,B,h,w]`,
    "delta_iters", "mask_last"}; with `tol` (inference only) the loop stops per image
    once its mean |delta| (full-res px) is below tol and returns "iters_used" `[B]`
    instead of the per-iteration arrays. Training mode adds "init_disp_up" `[B,H,W]`,
    "disp_up_iters" `[iters,B,H,W]` and the mono head's relative depth "mono_depth"
    `[B,H/4,W/4]`. `stop_disp_grad` reproduces the original's
    detach of the disparity at the top of every iteration; False backpropagates
    through all iterations. `intermediates` adds "stages": every named stage of the
    initial stage and iteration 0's internals under the reference's names.
    `backbone_images` (left, right): the pair the frozen, detached branch (DINOv2 and
    the mono head) sees instead of left/right (see `InitialStage`). `vit_out`: that
    branch's DINOv2 output, `encode_vit(params, cfg, *backbone pair)`, computed before.
    """
    enc_p, unit_p = split_params(params)
    e = InitialStage(cfg).apply({"params": enc_p}, left, right, train, backbone_images, vit_out)
    unit = build_recurrent_unit(cfg)
    r = refine(unit, unit_p, e["unit_inputs"], e["volume"], e["disp0"], iters, train=train,
               stop_disp_grad=stop_disp_grad, remat=cfg.remat, unroll=cfg.unroll, tol=tol)
    out = {k: r[k] for k in ("disp_iters", "delta_iters", "iters_used") if k in r}
    out["disp_last"] = r["disp_last"]  # `[B,h,w]` 1/4-res px, where each image stopped
    if train:
        out.update(init_disp_up=e["init_disp_up"], disp_up_iters=r["disp_up_iters"], disp=r["disp_up_iters"][-1],
                   mono_depth=e["mono_depth"])
    else:
        out.update(disp=convex_upsample(r["disp_last"], r["mask_last"]), mask_last=r["mask_last"])
    if intermediates:
        out["stages"] = dict(e, **_iteration0(cfg, unit, unit_p, e, enc_p, left.shape))
    return out


def _iteration0(cfg, unit, unit_p, e, enc_p, shape):
    """Iteration 0's internals and the interpolated positional embedding."""
    it = first_step_internals(unit, unit_p, e["unit_inputs"], e["volume"], e["disp0"])
    s = {"corr_iter0": it["corr"], "motion_iter0": it["motion"]}
    if it.get("structure") is not None:
        s.update(structure_iter0=it["structure"], norm_disp_iter0=it["norm_disp"])
    s.update({f"net_iter0_{i}": n for i, n in enumerate(it["state"])})
    p = cfg.vit.patch_size
    gh, gw = (shape[1] * 7 // 8) // p, (shape[2] * 7 // 8) // p
    s["pos_embed_interp"] = interpolate_pos_embed(enc_p["fnet"]["pretrained"]["pos_embed"], cfg.vit.grid, gh, gw)
    return s
