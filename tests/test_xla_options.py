"""The XLA options ps-jax compiles each model's inference with: which model gets
which, a user's XLA_FLAGS winning, and the chosen program computing the original's
disparities (tiny golden case, 32 iterations, within the parity bound)."""
import numpy as np

from conftest import nhwc
from ps_jax import api, get_config, xla_options

DISP_TOL = 1e-3  # px: the whole-model parity bound (tests/test_model.py)


def test_tiny_compiles_without_ynnpack_wider_models_without_avx512_and_vitl_splits_off_dinov2(monkeypatch):
    monkeypatch.delenv("XLA_FLAGS", raising=False)
    off = ((xla_options.YNN_FUSION, ""),)
    assert xla_options.compiler_options(get_config("tiny"), "cpu") == off
    assert xla_options.compiler_options(get_config("tiny-convgru"), "cpu") == off  # same widths
    # small: Eigen without AVX-512, XLA's default with it or on an unknown CPU; ViT-L: the default
    assert xla_options.compiler_options(get_config("small"), "cpu", avx512=False) == off
    assert xla_options.compiler_options(get_config("small-convgru"), "cpu", avx512=False) == off
    assert xla_options.compiler_options(get_config("small"), "cpu", avx512=True) == ()
    # ViT-L: the iterations on Eigen, DINOv2 a program of its own on XLA's default, without
    # AVX-512; one program on XLA's defaults with it
    assert xla_options.compiler_options(get_config("vitl"), "cpu", avx512=False) == off
    assert xla_options.backbone_options(get_config("vitl"), "cpu", avx512=False) == ()
    assert xla_options.compiler_options(get_config("vitl"), "cpu", avx512=True) == ()
    assert xla_options.backbone_options(get_config("vitl"), "cpu", avx512=True) is None
    for name in ("tiny", "small"):  # one program
        for avx512 in (False, True):
            assert xla_options.backbone_options(get_config(name), "cpu", avx512=avx512) is None
    assert xla_options.backbone_options(get_config("vitl"), "gpu", avx512=False) is None
    assert xla_options.compiler_options(get_config("tiny"), "cpu", avx512=True) == off
    assert xla_options.cpu_has_avx512() in (True, False, None)
    assert xla_options.compiler_options(get_config("tiny"), "gpu") == ()  # a CPU option only
    # the user's own setting, any value, is left alone
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_experimental_ynn_fusion_type=dot --xla_force_host_platform_device_count=1")
    assert xla_options.compiler_options(get_config("tiny"), "cpu") == ()
    assert xla_options.backbone_options(get_config("vitl"), "cpu", avx512=False) is None
    monkeypatch.setenv("XLA_FLAGS", "--xla_force_host_platform_device_count=1")
    assert xla_options.compiler_options(get_config("tiny"), "cpu") == off
    # predict_jit hands back one jitted function per option set
    monkeypatch.setattr(xla_options, "cpu_has_avx512", lambda: True)
    assert api.predict_jit(get_config("small")) is api._predict
    monkeypatch.setattr(xla_options, "cpu_has_avx512", lambda: False)
    assert api.predict_jit(get_config("small")) is api.predict_jit(get_config("tiny"))
    assert api.predict_jit(get_config("tiny")) is api.predict_jit(get_config("tiny")) is not api._predict
    assert api.backbone_jit(get_config("small")) is None
    assert api.backbone_jit(get_config("vitl")) is api.backbone_jit(get_config("vitl")) is not None


def test_dinov2_as_a_program_of_its_own_gives_the_one_programs_disparity(tiny_params, golden, monkeypatch,
                                                                          tmp_path):
    """The tiny model run as ViT-L runs without AVX-512 (DINOv2 compiled on its own, its
    output handed to the rest), through the plain jitted path and the trace cache: with
    the rest's kernels the one program's disparity, with XLA's default kernels for DINOv2
    (YNNPACK, whose rounding differs by CPU) the original's (tiny golden, 32 iterations)."""
    import ps_jax
    from ps_jax import trace_cache

    params, cfg = tiny_params
    z = golden("case_64x128_b1")
    left, right = (np.asarray(nhwc(z[k]), np.float32)[0] for k in ("left", "right"))
    model = ps_jax.Model(params, cfg)
    monkeypatch.setattr(trace_cache, "folder", lambda: None)
    one = model.predict(left, right, iters=32)
    rest = xla_options.compiler_options(cfg)
    # the split alone: DINOv2 on its own with the rest's kernels
    monkeypatch.setattr(xla_options, "backbone_options", lambda cfg, *a, **k: rest)
    plain = model.predict(left, right, iters=32)
    monkeypatch.setattr(trace_cache, "folder", lambda: tmp_path)
    cached = model.predict(left, right, iters=32)
    entries = sorted(p.name.split("-")[1] for p in tmp_path.glob("predict-*.bin"))
    assert entries == ["backbone", "rest"], entries
    # read back (as a second process would): neither program traces the model again
    trace_cache._exported_program.cache_clear()
    from ps_jax import model as model_lib

    def untraced(*a, **k):
        raise AssertionError("the model was traced on a trace-cache hit")

    forward, encode_vit = model_lib.forward, model_lib.encode_vit
    monkeypatch.setattr(model_lib, "forward", untraced)
    monkeypatch.setattr(model_lib, "encode_vit", untraced)
    np.testing.assert_array_equal(model.predict(left, right, iters=32), cached)
    trace_cache._exported_program.cache_clear()
    ref = nhwc(z["disp_up_final"])[0, ..., 0]
    for split in (plain, cached):
        assert np.abs(split - one).max() < 1e-5  # the same kernels: 0 on a Zen 5, rounding at most
        assert np.abs(split - ref).max() < DISP_TOL
    monkeypatch.setattr(model_lib, "forward", forward)
    monkeypatch.setattr(model_lib, "encode_vit", encode_vit)
    monkeypatch.setattr(trace_cache, "folder", lambda: None)
    monkeypatch.setattr(xla_options, "backbone_options", lambda cfg, *a, **k: ())  # XLA's default kernels
    default_kernels = model.predict(left, right, iters=32)
    assert np.abs(default_kernels - ref).max() < DISP_TOL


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
