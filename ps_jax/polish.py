"""Polish: a full-resolution photometric correction of a predicted disparity, two steps.

Propagation, for the jumps: the network's 1/4-resolution disparity blurs a depth edge
over a few pixels, where each side's disparity lies a few pixels away along the row or
column. Every pixel tries its neighbours' disparities (``shifts``) as hypotheses, scored
by a ZNCC (below) over a small window of the right view warped by the shifted field, and
takes the best one when it scores clearly higher (``margin``) than its own, scores well
(``floor``) and lies within ``max_jump`` px of its own (a far hypothesis is more often a
false match in an occluded band than a missed jump).

Sub-pixel search, for the plain surfaces: the network matches at 1/4 resolution and
upsamples its disparity convexly, so on textured surfaces its error is sub-pixel but not
small (a median of about half a pixel on a real pair, where a pixel-wise matcher reaches a
fifth). The right view is warped by the disparity plus each of a few fixed offsets, a
zero-mean normalised cross-correlation (ZNCC) over a small window scores each offset, and
a parabola through the best one and its neighbours gives the sub-step. A pixel takes the
correction only where the evidence is clear: its window has texture, the best score is
high, the best offset is inside the searched range (not at its end) and the warped pixel
lies inside the right view; every other pixel keeps its disparity.

The hypotheses and offsets are one stacked axis scored by ``lax.map`` (no Python loop over
disparities, one map of scores per hypothesis in memory), so the polish is one
static-shape ``jit`` program. The defaults were chosen on held-out synthetic pairs
(``python -m train.heldout --dense``'s sets), never on a real pair.
"""

from __future__ import annotations

import dataclasses
from typing import Tuple

import jax
import jax.numpy as jnp

from .ops import sample_linear_zeros


@dataclasses.dataclass(frozen=True)
class PolishConfig:
    """Sub-pixel search: the ZNCC window is (2 ``radius`` + 1)^2 pixels; offsets
    ``-reach..reach`` in steps of ``step`` px; ``min_score``: the best ZNCC a pixel needs
    (of 1); ``min_std``: the window's grey-level standard deviation it needs (of 255);
    ``passes``: the search repeated from the polished disparity (0: no search).
    Propagation: ``shifts`` (dy, dx) the neighbours whose disparity each pixel tries (empty:
    none), scored over a (2 ``prop_radius`` + 1)^2 window; ``margin``, ``floor``,
    ``max_jump`` px: when a hypothesis wins (see the module's docstring)."""

    radius: int = 4
    reach: float = 3.0
    step: float = 0.25
    min_score: float = 0.95
    min_std: float = 4.0
    passes: int = 1
    shifts: Tuple[Tuple[int, int], ...] = ((0, 3), (0, -3), (0, 6), (0, -6), (0, 10), (0, -10),
                                           (3, 0), (-3, 0), (6, 0), (-6, 0))
    prop_radius: int = 2
    margin: float = 0.05
    floor: float = 0.8
    max_jump: float = 15.0

    def __post_init__(self):
        if self.radius < 1 or self.step <= 0 or self.reach < self.step or self.passes < 0 or self.prop_radius < 1:
            raise ValueError("PolishConfig: radius >= 1, prop_radius >= 1, step > 0, reach >= step and "
                             f"passes >= 0, got {self}")

    @property
    def offsets(self):
        k = int(round(self.reach / self.step))
        return jnp.arange(-k, k + 1, dtype=jnp.float32) * self.step


def _grey(img):
    """[B, H, W, 3] 0..255 -> [B, H, W] (ITU-R BT.601 luma weights)."""
    return jnp.einsum("bhwc,c->bhw", img.astype(jnp.float32), jnp.array([0.299, 0.587, 0.114], jnp.float32))


def _box_mean(x, radius: int):
    """Mean over a (2 radius + 1)^2 window, edge-replicated. [..., H, W] -> [..., H, W].
    Separable: a row pass then a column pass, 2k adds a pixel instead of k^2."""
    k = 2 * radius + 1
    lead = (1,) * (x.ndim - 2)
    pad = [(0, 0)] * (x.ndim - 2) + [(radius, radius), (radius, radius)]
    s = jnp.pad(x, pad, mode="edge")
    s = jax.lax.reduce_window(s, 0.0, jax.lax.add, lead + (1, k), (1,) * x.ndim, "VALID")
    s = jax.lax.reduce_window(s, 0.0, jax.lax.add, lead + (k, 1), (1,) * x.ndim, "VALID")
    return s / (k * k)


def _variance(a, radius: int, mean=None):
    """Grey-level variance over the window (``mean``: its box mean, when known)."""
    mean = _box_mean(a, radius) if mean is None else mean
    return jnp.maximum(_box_mean(a * a, radius) - mean * mean, 0.0)


def _scores(gl, gr, fields, radius: int, eps: float = 1e-3):
    """ZNCC over the window of the left view and the right view warped by each field.
    fields [K, B, H, W] -> [K, B, H, W]; one field at a time (``lax.map``), so the memory is
    K maps, not K x 8; the left view's window statistics once, outside the map."""
    xs = jnp.arange(gl.shape[-1], dtype=jnp.float32)
    ml = _box_mean(gl, radius)
    vl = _variance(gl, radius, ml)

    def zncc(d):
        r = sample_linear_zeros(gr, xs - d)
        mr = _box_mean(r, radius)
        cov = _box_mean(gl * r, radius) - ml * mr
        return cov / jnp.sqrt(vl * _variance(r, radius, mr) + eps)

    return jax.lax.map(zncc, fields)


def _pass(gl, gr, disp, cfg: PolishConfig):
    w = disp.shape[-1]
    offs = cfg.offsets  # [K]
    fields = disp[None] + offs[:, None, None, None]  # [K, B, H, W]
    score = _scores(gl, gr, fields, cfg.radius)
    lo, hi = disp + offs[0], disp + offs[-1]  # x - d stays inside the right view for every offset
    xs = jnp.arange(w, dtype=jnp.float32)
    inside = (xs - hi >= 0) & (xs - lo <= w - 1)
    std = jnp.sqrt(_variance(gl, cfg.radius))
    best = jnp.argmax(score, axis=0)  # [B, H, W]
    k = offs.shape[0]
    interior = (best > 0) & (best < k - 1)
    pick = lambda i: jnp.take_along_axis(score, jnp.clip(i, 0, k - 1)[None], axis=0)[0]
    c0, cm, cp = pick(best), pick(best - 1), pick(best + 1)
    curv = cm - 2 * c0 + cp  # < 0 at a true maximum
    # the parabola through the three scores peaks at (cm - cp) / (2 curv) steps from the best
    sub = jnp.where(curv < 0, 0.5 * (cm - cp) / jnp.where(curv < 0, curv, -1.0), 0.0)
    sub = jnp.clip(sub, -0.5, 0.5)
    corr = offs[best] + sub * cfg.step
    ok = interior & inside & (c0 >= cfg.min_score) & (std >= cfg.min_std) & (curv < 0)
    return jnp.where(ok, disp + corr, disp), ok


def _shifted(d, dy: int, dx: int):
    """``d`` [B, H, W] read ``(dy, dx)`` away: out[y, x] = d[y + dy, x + dx], edge-replicated."""
    h, w = d.shape[1:]
    p = jnp.pad(d, ((0, 0), (abs(dy), abs(dy)), (abs(dx), abs(dx))), mode="edge")
    return p[:, abs(dy) + dy:abs(dy) + dy + h, abs(dx) + dx:abs(dx) + dx + w]


def _propagate(gl, gr, disp, cfg: PolishConfig):
    cands = jnp.stack([disp] + [_shifted(disp, dy, dx) for dy, dx in cfg.shifts])  # [J, B, H, W]
    score = _scores(gl, gr, cands, cfg.prop_radius)
    best = jnp.argmax(score, axis=0)
    new = jnp.take_along_axis(cands, best[None], axis=0)[0]
    top = jnp.max(score, axis=0)
    ok = (top - score[0] > cfg.margin) & (top >= cfg.floor) & (jnp.abs(new - disp) <= cfg.max_jump)
    return jnp.where(ok, new, disp)


def polish(left, right, disp, cfg: PolishConfig = PolishConfig()):
    """The polished disparity and the pixels it changed.

    left, right ``[B, H, W, 3]`` (0..255, any float or uint8), disp ``[B, H, W]`` (left view,
    the input's pixels: x_right = x - disp) -> (``[B, H, W]`` float32, ``[B, H, W]`` bool,
    True where the last sub-pixel pass corrected the pixel). Propagation first, then the
    sub-pixel passes."""
    if left.shape != right.shape or left.ndim != 4 or left.shape[-1] != 3:
        raise ValueError(f"polish: left and right must both be [B, H, W, 3], got {left.shape} and {right.shape}")
    if disp.shape != left.shape[:3]:
        raise ValueError(f"polish: disparity must be [B, H, W] = {left.shape[:3]}, got {disp.shape}")
    gl, gr = _grey(left), _grey(right)
    d = disp.astype(jnp.float32)
    if cfg.shifts:
        d = _propagate(gl, gr, d, cfg)
    ok = jnp.zeros(d.shape, bool)
    for _ in range(cfg.passes):  # a static count of whole-image passes, not a loop over offsets
        d, ok = _pass(gl, gr, d, cfg)
    return d, ok
