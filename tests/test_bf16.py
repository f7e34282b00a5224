"""Mixed precision: bfloat16 operands, float32 accumulation in every product, and the
accuracy cost against float32 on the tiny golden case."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ps_jax.model import forward

from conftest import nhwc


def _products(jaxpr):
    """(primitive, operand dtype, preferred_element_type) of every dot / conv, nested too."""
    from jax.extend.core import jaxprs_in_params
    out = []
    for e in jaxpr.eqns:
        if e.primitive.name in ("dot_general", "conv_general_dilated"):
            out.append((e.primitive.name, e.invars[0].aval.dtype, e.params.get("preferred_element_type")))
        for sub in jaxprs_in_params(e.params):
            out += _products(sub)
    return out


def test_every_bf16_product_accumulates_in_float32(tiny_params):
    params, cfg = tiny_params
    x = jax.ShapeDtypeStruct((1, 64, 128, 3), jnp.float32)
    jaxpr = jax.make_jaxpr(lambda p, l, r: forward(p, cfg.replace(dtype="bfloat16"), l, r, 2)["disp"])(params, x, x)
    prods = _products(jaxpr.jaxpr)
    low = [p for p in prods if p[1] == jnp.bfloat16]
    assert len(low) > 100, f"only {len(low)} bfloat16 products"
    assert all(p[2] == jnp.float32 for p in low), [p for p in low if p[2] != jnp.float32][:5]
    # float32 mode: no product asks for a different accumulation (program unchanged)
    jaxpr32 = jax.make_jaxpr(lambda p, l, r: forward(p, cfg, l, r, 2)["disp"])(params, x, x)
    assert all(p[1] == jnp.float32 and p[2] in (None, jnp.float32) for p in _products(jaxpr32.jaxpr))


def test_bf16_disparity_close_to_float32(tiny_params, golden, tiny_forward):
    """Random-weight tiny model, 64x128, 32 iterations (disparities -6.5 .. 25.7 px):
    bfloat16 with float32 accumulation measured from float32, on a CPU with AVX-512 BF16
    / AMX: max 1.05 px, mean 0.22 px; on an AVX2-only CPU (XLA's bf16 products there are
    emulated, rounding otherwise): max 1.62 px, p99 1.17 px, mean 0.24 px, with this code
    and with the code before the chunked attention alike. Random weights make the 32
    iterations sensitive to rounding: the bounds hold for this fixture on both CPUs."""
    params, cfg = tiny_params
    z = golden("case_64x128_b1")
    left, right = jnp.asarray(nhwc(z["left"])), jnp.asarray(nhwc(z["right"]))
    bf = cfg.replace(dtype="bfloat16")
    disp = np.asarray(jax.jit(lambda p, l, r: forward(p, bf, l, r, 32)["disp"])(params, left, right))
    ref = tiny_forward("case_64x128_b1")["disp"]
    assert disp.dtype == np.float32 and np.all(np.isfinite(disp))
    diff = np.abs(disp - ref)
    p99 = np.percentile(diff, 99)
    assert diff.mean() < 0.3 and p99 < 1.25 and diff.max() < 2.0, (diff.mean(), p99, diff.max())
    assert np.abs(ref - z["disp_up_final"][:, 0]).max() < 1e-3  # the float32 reference is the golden
