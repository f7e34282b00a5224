"""Affine-Invariant Fusion of the stereo initial disparity with the mono depth,
and the warping of the right context by the initial disparity."""
from __future__ import annotations

from typing import Sequence


from . import ops


def fmap_sampler(ctx_right: Sequence, disp):
    """Warp each right context level `[B,h_i,w_i,C]` to the left view.

    Level 0 uses `disp` `[B,h,w]` (1/4-res px); each coarser level's disparity is
    resized (bilinear, align_corners=True) from the PREVIOUS level's and halved,
    exactly as the original chains them.
    """
    out, d = [], disp
    for i, feat in enumerate(ctx_right):
        if i > 0:
            hh, ww = feat.shape[1:3]
            d = ops.resize_bilinear_ac(d[..., None], hh, ww)[..., 0] / 2.0
        out.append(ops.warp_rows(feat, d))
    return out


def affine_invariant_fusion(init_disp, mono_depth, conf):
    """init_disp, mono_depth, conf `[B,h,w]` -> (fused disparity, norm_depth, aligned,
    scale `[B]`, shift `[B]` of init_disp).

    The mono depth is median/MAD-normalised, re-scaled with the initial disparity's
    own median/MAD, and blended by the confidence.
    """
    norm_depth, _, _ = ops.normalize_disparity(mono_depth)
    _, scale, shift = ops.normalize_disparity(init_disp)
    aligned = norm_depth * scale[:, None, None] + shift[:, None, None]
    fused = conf * init_disp + (1 - conf) * aligned
    return fused, norm_depth, aligned, scale, shift
