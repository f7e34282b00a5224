"""Differentiable refinement: gradients through all iterations (stop_disp_grad=False)
against central finite differences in float64, for parameters (the refinement, the
fusion, the cost volume) and input pixels.

Two things make a plain central difference disagree with autodiff here, neither of
them a gradient bug (every op is plain JAX; no custom derivative rules):

* The frozen branch (DINOv2 and the mono head) is detached, as the original runs it
  under no_grad: autodiff sends nothing through it to the images, while moving a pixel
  also moves the ViT features (the stereo head's input), the mono depth and the mono
  feature. The pixel checks hold that branch at the unperturbed pair
  (`forward(..., backbone_images=...)`); `test_detached_branch_share` measures what it
  leaves out. It is the whole 13 % of pixel (0,20,40,0): autodiff 2.558e-2, central
  difference 2.260e-2, the branch's share -2.977e-3.
* The loss is piecewise smooth (ReLU sides, the lookup's and the warps' linear taps,
  the medians' sort order, |norm_depth - norm_disp|), with so many switches that a
  1e-6 interval often contains one: of the first 150 weights of the hourglass's stem
  convolution, 49 move a leaky-ReLU input of the hourglass across zero within +-1e-6,
  and the plain central difference of the one below is 1.09 off autodiff's 154.09
  (0.7 %) while a 10x smaller step matches it. The checks
  take the differences of the smooth piece that holds at the evaluation point
  (`smooth_piece.py`: every discrete decision frozen there), which is what autodiff
  differentiates; `test_kink_inside_the_step` documents the switch.

The images' gradient is probed along directions over many pixels (see PATCH): a single
grey value's derivative sits too close to the loss's float64 rounding at this step.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ps_jax.config import PRESETS, ViTConfig
from ps_jax.model import forward, init_params
from conftest import fast_jit
from smooth_piece import smooth_piece

pytestmark = pytest.mark.slow  # compiles the float64 model four times

# Step 1e-6: float64 rounding of the ~3e2 loss costs ~1e-8..1e-7 absolute for a
# parameter (only what lies after it moves), up to ~8e-7 for the image (see PATCH); the
# smooth piece has no switch to cross, so truncation (~eps^2) is the rest.
EPS = 1e-6
RTOL = 1e-5  # |autodiff - FD| <= RTOL * |FD| + ATOL
ATOL = 1e-7
ITERS = 3

# (param path, index): one per part of the model the disparity chain runs through.
PROBES = [
    (("update_block", "disp_head", "conv2", "bias"), (0,)),
    (("update_block", "stereo_pru_0", "out_conv", "kernel"), (0, 0, 3, 5)),
    (("update_block", "motion_encoder", "convc1", "kernel"), (0, 0, 7, 2)),
    (("update_block", "update_1_1", "bias"), (2,)),
    (("hnet_0_1", "bias"), (1,)),
    (("conf_1", "kernel"), (0, 0, 4, 0)),  # reaches the loss only through the disparity
    (("classifier", "kernel"), (1, 1, 1, 2, 0)),  # the cost volume, before the soft-argmin
    (("hourglass", "corr_stem", "conv", "kernel"), (1, 1, 1, 2, 0)),  # the 3-D hourglass
]
KINKED = (("hourglass", "corr_stem", "conv", "kernel"), (0, 0, 2, 1, 2))  # a switch within EPS: see the module doc
PIXELS = [(0, 20, 40, 0), (0, 33, 90, 2)]  # (b, y, x, channel) of the left image
# The images' gradient is probed along random-sign directions: a 17x17x3 patch around
# each pixel above, and the whole left image. A single grey value's derivative is ~1e-2,
# and the loss's float64 rounding (~1e-14 of ~3e2, from the stem on every value moves)
# costs up to 8e-7 absolute at this step, ~1e-4 of that: with an earlier random init the
# same single-pixel central difference compiled as two programs measured 9.5050e-3 and
# 9.5027e-3 (autodiff 9.5033e-3).
# Along these directions the derivatives are 1..3 and the floor is far below RTOL.
PATCH = 8  # half-width


def _get(tree, path):
    for k in path:
        tree = tree[k]
    return tree


def _set(tree, path, value):
    if len(path) == 1:
        return {**tree, path[0]: value}
    return {**tree, path[0]: _set(tree[path[0]], path[1:], value)}


def _ok(ad, fd):
    return abs(ad - fd) <= RTOL * abs(fd) + ATOL


@pytest.fixture(scope="module")
def x64():
    with jax.enable_x64(True):
        yield


@pytest.fixture(scope="module")
def model64(x64):
    cfg = PRESETS["tiny"].replace(vit=ViTConfig(32, 4, 2, layers=(0, 1, 2, 3)), dtype="float64")
    params = init_params(cfg, 3)
    params = jax.tree_util.tree_map(lambda a: jnp.asarray(a, jnp.float64), params)
    rng = np.random.default_rng(0)
    base = rng.uniform(0, 255, (1, 64, 136, 3))
    left, right = jnp.asarray(base[:, :, 8:]), jnp.asarray(base[:, :, :128])
    weights = jnp.asarray(rng.normal(size=(1, 64, 128)))

    def loss(p, l, lb, stop=False):
        """l: the left image the network sees; lb: the one its frozen branch sees."""
        out = forward(p, cfg, l, right, ITERS, stop_disp_grad=stop, backbone_images=(lb, right))
        return jnp.sum(weights * out["disp"])

    f = fast_jit(loss)
    piece = fast_jit(smooth_piece(loss))

    def fs(p, l, lb):  # the smooth piece that holds at (params, left, left)
        return piece((params, left, left), (p, l, lb))

    g = fast_jit(jax.grad(loss, argnums=(0, 1, 2)))(params, left, left)
    g_stop = fast_jit(jax.grad(lambda p: loss(p, left, left, True)))(params)
    return dict(params=params, left=left, f=f, fs=fs, g=g, g_stop=g_stop)


def _directions(shape):
    signs = np.random.default_rng(1).choice([-1.0, 1.0], size=shape)
    out = {}
    for b, y, x, _ in PIXELS:
        mask = np.zeros(shape)
        mask[b, y - PATCH:y + PATCH + 1, x - PATCH:x + PATCH + 1, :] = 1.0
        out[f"patch at {(y, x)}"] = jnp.asarray(signs * mask)
    out["whole image"] = jnp.asarray(signs)
    return out


def _param_fd(fun, params, left, path, idx, eps=EPS):
    leaf = _get(params, path)
    e = jnp.zeros_like(leaf).at[idx].set(eps)
    return float((fun(_set(params, path, leaf + e), left, left)
                  - fun(_set(params, path, leaf - e), left, left)) / (2 * eps))


def test_gradients_match_finite_differences(model64):
    m = model64
    params, left, g = m["params"], m["left"], m["g"]
    assert m["f"](params, left, left).dtype == jnp.float64
    # the smooth piece is the loss itself at the base point
    assert float(m["fs"](params, left, left)) == pytest.approx(float(m["f"](params, left, left)), rel=1e-12)
    report = []
    for path, idx in PROBES:
        fd = _param_fd(m["fs"], params, left, path, idx)
        ad = float(_get(g[0], path)[idx])
        report.append((path, ad, fd, abs(ad - fd) / abs(fd)))
        assert _ok(ad, fd), report[-1]
        assert abs(fd) > 1e-6, f"{path} does not reach the loss: the probe checks nothing"
    for r in report:
        print("relative |AD - FD|", *r)
    # The gradient with respect to the input image exists everywhere and is finite.
    gl = np.asarray(g[1])
    assert np.isfinite(gl).all() and np.abs(gl).max() > 0
    # Detaching the disparity (the original's recipe) cuts conf off entirely.
    assert float(jnp.abs(_get(m["g_stop"], ("conf_1", "kernel"))).max()) == 0.0
    assert float(jnp.abs(_get(g[0], ("conf_1", "kernel"))).max()) > 0.0


def test_input_pixel_gradients_match_finite_differences(model64):
    m = model64
    params, left, g = m["params"], m["left"], m["g"]
    report = []
    for name, d in _directions(left.shape).items():
        e = EPS * d
        # the network sees the perturbed image, the detached frozen branch the unperturbed one
        fd = float((m["fs"](params, left + e, left) - m["fs"](params, left - e, left)) / (2 * EPS))
        ad = float(jnp.sum(g[1] * d))
        report.append((name, ad, fd, abs(ad - fd) / abs(fd)))
        assert _ok(ad, fd), report[-1]
        assert abs(fd) > 0.5
    for r in report:
        print("relative |AD - FD|", *r)


def test_detached_branch_share(model64):
    """Autodiff sends nothing through the frozen branch; a finite difference that moves
    its input too differs from autodiff by exactly that branch's share."""
    m = model64
    params, left, g, fs = m["params"], m["left"], m["g"], m["fs"]
    assert float(jnp.abs(g[2]).max()) == 0.0  # no gradient reaches the frozen branch's input
    for name, d in _directions(left.shape).items():
        e = EPS * d
        full = float((fs(params, left + e, left + e) - fs(params, left - e, left - e)) / (2 * EPS))
        share = float((fs(params, left, left + e) - fs(params, left, left - e)) / (2 * EPS))
        ad = float(jnp.sum(g[1] * d))
        # the share is far beyond the tolerance (what a check moving the branch trips on) ...
        assert abs(ad - full) > 100 * (RTOL * abs(full) + ATOL), (name, ad, full)
        # ... and accounts for the whole difference
        assert _ok(ad + share, full), (name, ad, share, full)


def test_kink_inside_the_step(model64):
    """The hourglass probe's plain central difference straddles a switch: 1.09 off
    autodiff's 154.09, while a 10x smaller step and the smooth piece both match it."""
    m = model64
    params, left, g = m["params"], m["left"], m["g"]
    path, idx = KINKED
    ad = float(_get(g[0], path)[idx])
    plain = _param_fd(m["f"], params, left, path, idx)
    assert abs(ad - plain) > 10 * (RTOL * abs(plain) + ATOL), (ad, plain)
    assert _ok(ad, _param_fd(m["f"], params, left, path, idx, EPS / 10))
    assert _ok(ad, _param_fd(m["fs"], params, left, path, idx))
