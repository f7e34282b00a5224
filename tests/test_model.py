"""Whole-model parity on the tiny golden cases (test mode, 32 iterations) and the
stage-by-stage intermediates, each within 1e-4 relative."""
import numpy as np
import pytest

from conftest import CASES, nhwc, rel_err

STAGE_TOL = 1e-4  # max-abs error / max-abs of the reference, every stored intermediate
DISP_TOL = 1e-3  # px, each iteration's disparity and the final upsampled one


INPUTS = {"left", "right", "synthetic_disp", "meta"}  # the case's inputs, not model outputs


def _stages(out, b):
    e = out["stages"]
    s = {f"vit_layer{i}": e["vit_layers"][i].reshape(2 * b, -1, e["vit_layers"][i].shape[-1]) for i in range(4)}
    s.update({f"vit_cls{i}": e["vit_cls"][i] for i in range(4)})
    s.update({f"dpt_stereo_p{i + 1}": nhwc_inv(e["dpt_stereo"][i]) for i in range(4)})
    s["mono_ctx"] = nhwc_inv(e["mono_ctx"])
    s["mono_depth"] = e["mono_depth"][:, None]
    for i, n in enumerate(("f4", "f8", "f16", "f32")):
        s[f"feat_left_{n}"] = nhwc_inv(e["feats"][i][:b])
        s[f"feat_right_{n}"] = nhwc_inv(e["feats"][i][b:])
    s.update({f"stem_{i}": nhwc_inv(e["stems"][i]) for i in range(5)})
    for k in ("match_left", "match_right", "gwc_volume", "gev", "vit_input", "stem_input",
              "corr_iter0", "structure_iter0", "motion_iter0"):
        s[k] = nhwc_inv(e[k])
    s["cost_logits"] = e["cost_logits"]
    s["pos_embed_interp"] = e["pos_embed_interp"]
    for k in ("init_disp", "conf", "norm_depth", "aligned_depth", "disp_fused", "norm_disp_iter0"):
        s[k] = e[k][:, None]
    for k in ("init_scale", "init_shift"):
        s[k] = e[k][:, None]
    for i in range(4):
        for k in ("ctx_stereo", "warped_ctx_right", "net_init"):
            s[f"{k}_{i}"] = nhwc_inv(e[k][i])
        s[f"net_iter0_{i}"] = nhwc_inv(e[f"net_iter0_{i}"])
    s["mask_last"] = nhwc_inv(out["mask_last"])
    return s


def _iteration_keys(z):
    return {k for k in z if k.startswith(("disp_iter", "delta_iter")) or k == "disp_up_final"}


def nhwc_inv(x):
    x = np.asarray(x)
    return x.transpose(0, 3, 1, 2) if x.ndim == 4 else x.transpose(0, 4, 1, 2, 3)


@pytest.mark.parametrize("case", CASES)
def test_every_stage_matches_golden(case, golden, tiny_forward):
    z = golden(case)
    out = tiny_forward(case)
    worst = {}
    for name, ours in _stages(out, z["left"].shape[0]).items():
        if name in z:  # case b leaves out vit_input / stem_input (README of the fixture)
            worst[name] = rel_err(ours, z[name])
    bad = {k: v for k, v in worst.items() if v > STAGE_TOL}
    assert not bad, f"stages over {STAGE_TOL} relative: {bad}"
    # Every golden array is compared: here, by the iteration test, or is an input.
    unchecked = set(z) - set(worst) - _iteration_keys(z) - INPUTS
    assert not unchecked, f"golden arrays nobody compares: {sorted(unchecked)}"


@pytest.mark.parametrize("case", CASES)
def test_each_iteration_and_final_disparity(case, golden, tiny_forward):
    z = golden(case)
    out = tiny_forward(case)
    errs = [np.abs(out["disp_iters"][k][:, None] - z[f"disp_iter{k:02d}"]).max() for k in range(32)]
    deltas = [rel_err(out["delta_iters"][k][:, None], z[f"delta_iter{k:02d}"]) for k in range(32)]
    assert max(errs) < DISP_TOL, f"worst iteration {int(np.argmax(errs))}: {max(errs)} px"
    assert max(deltas) < STAGE_TOL * 10  # deltas are differences of nearby disparities
    final = np.abs(out["disp"][:, None] - z["disp_up_final"]).max()
    assert final < DISP_TOL, final


def test_predict_matches_golden_and_crops(golden, tiny_params):
    import ps_jax
    params, cfg = tiny_params
    model = ps_jax.Model(params, cfg)
    z = golden("case_96x160_b2")
    left, right = nhwc(z["left"]), nhwc(z["right"])
    disp = model.predict(left, right)
    assert disp.shape == (2, 96, 160) and disp.dtype == np.float32
    assert np.abs(disp - z["disp_up_final"][:, 0]).max() < DISP_TOL
    one = model.predict(left[0].astype(np.uint8), right[0].astype(np.uint8), iters=2)
    assert one.shape == (96, 160)
    # An odd size is padded to 32 (replicate, split evenly) and cropped back.
    odd = model.predict(left[0, :83, :141], right[0, :83, :141], iters=2)
    assert odd.shape == (83, 141) and np.isfinite(odd).all()


def test_pad_amounts_match_input_padder():
    from ps_jax import pad_amounts
    assert pad_amounts(375, 1242) == ((4, 5), (3, 3))  # KITTI
    assert pad_amounts(400, 881) == ((8, 8), (7, 8))  # DrivingStereo half
    assert pad_amounts(540, 960) == ((2, 2), (0, 0))
    assert pad_amounts(500, 741) == ((6, 6), (13, 14))  # Motorcycle


@pytest.mark.parametrize("left,right,msg", [
    (np.zeros((64, 64, 4), np.uint8), np.zeros((64, 64, 4), np.uint8), "RGB"),
    (np.zeros((64, 96, 3), np.uint8), np.zeros((64, 64, 3), np.uint8), "differ in shape"),
    (np.zeros((40, 96, 3), np.uint8), np.zeros((40, 96, 3), np.uint8), "at least 64"),
    (np.zeros((64, 96, 3), np.int64), np.zeros((64, 96, 3), np.int64), "dtype"),
    (np.full((64, 96, 3), np.nan, np.float32), np.zeros((64, 96, 3), np.float32), "NaN"),
])
def test_predict_rejects_bad_input(left, right, msg, tiny_params):
    import ps_jax
    params, cfg = tiny_params
    with pytest.raises(ValueError, match=msg):
        ps_jax.Model(params, cfg).predict(left, right, iters=1)


def test_constant_mono_depth_gives_finite_output(tiny_params):
    """The original divides 0 by 0 when the mono depth is constant (all-NaN output)."""
    import jax
    import ps_jax
    params, cfg = tiny_params
    dead = jax.tree_util.tree_map(lambda x: x, params)
    head = dead["fnet"]["mono_head"]["scratch"]
    head["output_conv2_2"] = {"kernel": np.zeros_like(head["output_conv2_2"]["kernel"]),
                              "bias": np.full_like(head["output_conv2_2"]["bias"], -1.0)}  # ReLU -> 0
    rng = np.random.default_rng(0)
    left = rng.integers(0, 255, (64, 128, 3)).astype(np.uint8)
    disp = ps_jax.Model(dead, cfg).predict(left, np.roll(left, -3, axis=1), iters=3)
    assert np.isfinite(disp).all()


@pytest.mark.heavy
def test_vitl_end_to_end_256x512():
    """The official preset with random weights on a 256x512 pair: finite output."""
    import jax
    import ps_jax
    cfg = ps_jax.get_config("vitl")
    model = ps_jax.Model(ps_jax.init_params(cfg, jax.random.PRNGKey(1), 256, 512), cfg, trained=False)
    rng = np.random.default_rng(0)
    left = rng.integers(0, 255, (256, 512, 3)).astype(np.uint8)
    disp = model.predict(left, np.roll(left, -8, axis=1), iters=32)
    assert disp.shape == (256, 512) and np.isfinite(disp).all()
