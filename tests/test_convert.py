"""Converter: bit-exact round trips, manifests fully accounted for, strict errors,
the DAv2 initialisation mapping, orbax directories, the CLI."""
import re
import subprocess
import sys

import numpy as np
import pytest
from flax import traverse_util

from conftest import REF, ROOT, require_ref, subprocess_env
from ps_jax import checkpoint as ck
from ps_jax import convert as cv


def manifest(name):
    path = require_ref(REF / name)
    rows = [line.split("\t") for line in path.read_text().splitlines() if line.strip()]
    return {k: tuple(int(d) for d in s.split(",")) for k, s, _ in rows}


def random_state(shapes, seed=0):
    rng = np.random.default_rng(seed)
    return {k: rng.standard_normal(s).astype(np.float32) for k, s in shapes.items()}


def test_tiny_round_trip_bit_exact(tiny_dir, tmp_path):
    state = cv.read_state_dict(tiny_dir / "promptstereo_tiny.safetensors")
    cfg = cv.infer_config(state)
    params = cv.params_from_state_dict(state, cfg)
    back = ck.params_to_state_dict(params)
    assert set(back) == set(state) and len(back) == 486
    assert all(np.array_equal(back[k], state[k]) for k in state)
    out = tmp_path / "export.safetensors"
    cv.save_torch(out, params)
    from safetensors import safe_open
    with safe_open(str(out), "np") as f:
        assert f.metadata() == {"format": "pt"}
    again = cv.read_state_dict(out)
    assert all(np.array_equal(again[k], state[k]) for k in state)


def test_torch_loads_the_export(tiny_dir, tmp_path):
    torch = pytest.importorskip("torch")
    state = cv.read_state_dict(tiny_dir / "promptstereo_tiny.safetensors")
    params = cv.params_from_state_dict(state, cv.infer_config(state))
    cv.save_torch(tmp_path / "w.pth", params)
    sd = torch.load(str(tmp_path / "w.pth"), weights_only=True)
    assert all(torch.equal(sd[k], torch.from_numpy(state[k])) for k in state)


@pytest.mark.parametrize("name,preset,max_disp", [("promptstereo_vitl_keys.tsv", "vitl", 192),
                                                  ("promptstereo_vits_small_keys.tsv", "small", 192)])
def test_manifests_convert_with_every_key(name, preset, max_disp):
    shapes = manifest(name)
    state = random_state(shapes)
    cfg = cv.infer_config(state)
    from ps_jax.config import get_config
    assert cfg == get_config(preset)
    params = cv.params_from_state_dict(state, cfg)
    back = ck.params_to_state_dict(params)
    assert list(back) and set(back) == set(shapes)
    assert all(np.array_equal(back[k], state[k]) for k in shapes)
    n = sum(v.size for v in traverse_util.flatten_dict(params).values())
    assert n == {"vitl": 408_438_379, "small": 30_514_867}[preset]
    assert cv.infer_config(state, max_disp=576).max_disp == 576


@pytest.mark.parametrize("name", ["depth_anything_v2_vitl_keys.tsv", "depth_anything_v2_vits_keys.tsv"])
def test_dav2_manifests_infer(name):
    state = random_state(manifest(name))
    cfg = cv.infer_config(state)
    assert cfg.vit.embed_dim == {"vitl": 1024, "vits": 384}[name.split("_")[3]]
    assert cv.is_dav2(state)


def test_strict_errors_name_the_tensor(tiny_dir):
    state = cv.read_state_dict(tiny_dir / "promptstereo_tiny.safetensors")
    cfg = cv.infer_config(state)
    renamed = dict(state)
    renamed["desc.1.weigth"] = renamed.pop("desc.1.weight")
    with pytest.raises(ck.CheckpointError, match=r"missing: desc\.1\.weight \(8, 16, 1, 1\).*unexpected: desc\.1\.weigth"):
        cv.params_from_state_dict(renamed, cfg)
    missing = {k: v for k, v in state.items() if k != "hnet.2.1.bias"}
    with pytest.raises(ck.CheckpointError, match=r"1 missing: hnet\.2\.1\.bias \(32,\)"):
        cv.params_from_state_dict(missing, cfg)
    reshaped = dict(state)
    reshaped["classifier.weight"] = np.zeros((1, 4, 3, 3, 2), np.float32)
    with pytest.raises(ck.CheckpointError, match=r"classifier\.weight: checkpoint \(1, 4, 3, 3, 2\), model expects \(1, 4, 3, 3, 3\)"):
        cv.params_from_state_dict(reshaped, cfg)
    with pytest.raises(ck.CheckpointError, match="mis-shaped"):
        cv.params_from_state_dict(state, cfg.replace(features=48, feat_dim=(8, 16, 24, 48)))


@pytest.mark.slow  # compiles the model's init
def test_dav2_initialisation_bit_exact(tiny_dir):
    """The 343 tensors upstream copies from the DAv2 checkpoint equal the safetensors."""
    dav2 = cv.read_state_dict(tiny_dir / "depth_anything_v2_tiny.pth")
    ref = cv.read_state_dict(tiny_dir / "promptstereo_tiny.safetensors")
    cfg = cv.infer_config(dav2)
    got = ck.params_to_state_dict(cv.init_from_dav2(dav2, cfg))
    pat = re.compile(r"^(fnet\.(pretrained|mono_head|stereo_head)\.|update_block\.stereo_pru\.\d\.(out_conv|resConfUnit1|resConfUnit2)\.)")
    keys = [k for k in ref if pat.match(k)]
    assert len(keys) == 343
    assert all(np.array_equal(got[k], ref[k]) for k in keys)
    assert set(got) == set(ref)
    # every DAv2 tensor is used; a stray one is an error
    with pytest.raises(ck.CheckpointError, match="unexpected tensor.*extra.weight"):
        cv.init_from_dav2({**dav2, "extra.weight": np.zeros(3, np.float32)}, cfg)
    short = {k: v for k, v in dav2.items() if k != "depth_head.scratch.refinenet2.out_conv.bias"}
    with pytest.raises(ck.CheckpointError, match=r"missing from the DAv2 checkpoint: depth_head\.scratch\.refinenet2\.out_conv\.bias"):
        cv.init_from_dav2(short, cfg)


@pytest.mark.slow  # two converter subprocesses
def test_orbax_round_trip_and_cli(tiny_dir, tmp_path):
    src = tiny_dir / "promptstereo_tiny.safetensors"
    out = tmp_path / "tiny_orbax"
    r = subprocess.run([sys.executable, str(ROOT / "convert" / "torch_to_flax.py"), str(src), str(out), "--max-disp", "128"],
                       env=subprocess_env(), capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    params, cfg = cv.load_orbax(out)
    assert cfg.max_disp == 128 and cfg.vit.num_heads == 2
    state = cv.read_state_dict(src)
    back = ck.params_to_state_dict(params)
    assert all(np.array_equal(back[k], state[k]) for k in state)
    # directory -> torch file, through the importable function of the package
    from convert import torch_to_flax
    torch_to_flax.convert(out, tmp_path / "back.safetensors")
    again = cv.read_state_dict(tmp_path / "back.safetensors")
    assert all(np.array_equal(again[k], state[k]) for k in state)
    # bad input: one clear line, exit 2
    bad = tmp_path / "bad.safetensors"
    from safetensors.numpy import save_file
    save_file({k: v for k, v in state.items() if k != "conf.1.bias"}, str(bad))
    # the same through the module form, from another folder
    r = subprocess.run([sys.executable, "-m", "convert.torch_to_flax", str(bad), str(tmp_path / "x")],
                       cwd=tmp_path, env=subprocess_env(), capture_output=True, text=True)
    assert r.returncode == 2 and "conf.1.bias (1,)" in r.stderr and not (tmp_path / "x").exists()


def test_load_model_paths(tiny_dir, tmp_path):
    import ps_jax
    m = ps_jax.load_model(tiny_dir / "promptstereo_tiny.safetensors")
    assert m.trained and m.config.vit.embed_dim == 32 and m.config.max_disp == 64
    d = ps_jax.load_model(tiny_dir / "depth_anything_v2_tiny.pth", max_disp=64)
    assert not d.trained and d.config.max_disp == 64
    with pytest.raises(FileNotFoundError, match="checkpoint not found"):
        ps_jax.load_model(tmp_path / "nope.safetensors")
    with pytest.raises(ValueError, match="unknown checkpoint format"):
        (tmp_path / "w.onnx").write_bytes(b"x")
        ps_jax.load_model(tmp_path / "w.onnx")


def test_custom_width_needs_preset():
    import jax
    import ps_jax
    from ps_jax.config import PRESETS, ViTConfig
    cfg = PRESETS["tiny"].replace(vit=ViTConfig(48, 12, 3, layers=(2, 5, 8, 11)))
    state = ck.params_to_state_dict(ps_jax.init_params(cfg, jax.random.PRNGKey(0)))
    with pytest.raises(ck.CheckpointError, match="embed_dim 48.*pass a preset"):
        cv.infer_config(state)
    assert cv.infer_config(state, preset=cfg) == cfg


def test_transposed_conv_set_is_read_off_the_model():
    from ps_jax import get_config
    from ps_jax.layers import ConvTranspose

    keys = ck.transposed_conv_keys()
    ref = cv.reference_shapes(get_config("tiny"))
    flat = {ck.path_to_torch_key(p): v for p, v in traverse_util.flatten_dict(ref).items()}
    assert keys <= set(flat) and all(k.endswith(".weight") for k in keys)
    # the DPT resize layers are square (16 -> 16 and 32 -> 32 channels in the tiny preset)
    square = {k for k in keys if flat[k].shape[-1] == flat[k].shape[-2]}
    assert {"fnet.stereo_head.resize_layers.0.weight", "fnet.mono_head.resize_layers.1.weight"} <= square
    assert ConvTranspose.__name__ == "ConvTranspose" and len(keys) == 12


@pytest.mark.parametrize("key, k, s", [("fnet.stereo_head.resize_layers.0.weight", 4, 4),
                                       ("fnet.stereo_head.resize_layers.1.weight", 2, 2)])
def test_square_transposed_conv_layout_against_torch(key, k, s, monkeypatch):
    """A square transposed conv in the conv layout passes every shape check, so the
    converted kernel is run against torch's conv_transpose2d: right with the layout
    the model's module type gives, wrong when that key is treated as a plain conv."""
    torch = pytest.importorskip("torch")
    from ps_jax.layers import ConvTranspose

    rng = np.random.default_rng(0)
    c = 8
    w = rng.standard_normal((c, c, k, k)).astype(np.float32)  # torch [in, out, kh, kw]
    b = rng.standard_normal(c).astype(np.float32)
    x = rng.standard_normal((1, 5, 6, c)).astype(np.float32)
    want = torch.nn.functional.conv_transpose2d(torch.from_numpy(x.transpose(0, 3, 1, 2)), torch.from_numpy(w),
                                                torch.from_numpy(b), stride=s).numpy().transpose(0, 2, 3, 1)

    def run():
        kernel = ck._to_flax(key, w)
        assert kernel.shape == (k, k, c, c)
        return np.asarray(ConvTranspose(c, k, s).apply({"params": {"kernel": kernel, "bias": b}}, x))

    np.testing.assert_allclose(run(), want, rtol=1e-5, atol=1e-5)
    keys = ck.transposed_conv_keys()
    monkeypatch.setattr(ck, "transposed_conv_keys", lambda: keys - {key})
    assert np.abs(run() - want).max() > 1e-2  # the wrong layout is visible in the numbers
