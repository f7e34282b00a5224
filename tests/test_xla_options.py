"""The XLA options ps-jax compiles each model's inference with: which model gets
which, a user's XLA_FLAGS winning, and the chosen program computing the original's
disparities (tiny golden case, 32 iterations, within the parity bound)."""
import numpy as np

from conftest import nhwc
from ps_jax import api, get_config, xla_options

DISP_TOL = 1e-3  # px: the whole-model parity bound (tests/test_model.py)


def test_tiny_compiles_without_ynnpack_small_without_avx512_and_vitl_keeps_the_default(monkeypatch):
    monkeypatch.delenv("XLA_FLAGS", raising=False)
    off = ((xla_options.YNN_FUSION, ""),)
    assert xla_options.compiler_options(get_config("tiny"), "cpu") == off
    assert xla_options.compiler_options(get_config("tiny-convgru"), "cpu") == off  # same widths
    # small: Eigen without AVX-512, XLA's default with it or on an unknown CPU; ViT-L: the default
    assert xla_options.compiler_options(get_config("small"), "cpu", avx512=False) == off
    assert xla_options.compiler_options(get_config("small-convgru"), "cpu", avx512=False) == off
    assert xla_options.compiler_options(get_config("small"), "cpu", avx512=True) == ()
    for avx512 in (False, True):
        assert xla_options.compiler_options(get_config("vitl"), "cpu", avx512=avx512) == ()
    assert xla_options.compiler_options(get_config("tiny"), "cpu", avx512=True) == off
    assert xla_options.cpu_has_avx512() in (True, False, None)
    assert xla_options.compiler_options(get_config("tiny"), "gpu") == ()  # a CPU option only
    # the user's own setting, any value, is left alone
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_experimental_ynn_fusion_type=dot --xla_force_host_platform_device_count=1")
    assert xla_options.compiler_options(get_config("tiny"), "cpu") == ()
    monkeypatch.setenv("XLA_FLAGS", "--xla_force_host_platform_device_count=1")
    assert xla_options.compiler_options(get_config("tiny"), "cpu") == off
    # predict_jit hands back one jitted function per option set
    monkeypatch.setattr(xla_options, "cpu_has_avx512", lambda: True)
    assert api.predict_jit(get_config("small")) is api._predict
    monkeypatch.setattr(xla_options, "cpu_has_avx512", lambda: False)
    assert api.predict_jit(get_config("small")) is api.predict_jit(get_config("tiny"))
    assert api.predict_jit(get_config("tiny")) is api.predict_jit(get_config("tiny")) is not api._predict


def test_the_chosen_program_has_no_ynnpack_fusion_and_the_original_disparity(tiny_params, golden, monkeypatch):
    monkeypatch.delenv("XLA_FLAGS", raising=False)
    params, cfg = tiny_params
    z = golden("case_64x128_b1")
    left, right = (np.asarray(nhwc(z[k]), np.float32) for k in ("left", "right"))
    args = (params, left, right, np.int32(32), np.float32(-1))
    assert xla_options.compiler_options(cfg, "cpu") != (), f"features={cfg.features}: YNNPACK expected off"
    chosen = api.predict_jit(cfg).lower(*args, cfg=cfg).compile()
    default = api._predict.lower(*args, cfg=cfg).compile()
    assert "__ynn_fusion" in default.as_text()  # XLA's default hands convolutions to YNNPACK
    assert "__ynn_fusion" not in chosen.as_text()
    disp = np.asarray(chosen(*args)[0])
    ref = nhwc(z["disp_up_final"])[..., 0]
    assert np.abs(disp - ref).max() < DISP_TOL
    np.testing.assert_allclose(disp, np.asarray(default(*args)[0]), atol=DISP_TOL, rtol=0)
