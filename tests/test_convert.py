"""Converter: bit-exact round trips, manifests fully accounted for, strict errors,
the DAv2 initialisation mapping, orbax directories, the CLI."""
import re
import subprocess
import sys

import jax
import numpy as np
import pytest
from flax import traverse_util

from conftest import REF, ROOT, count_compiles, require_ref, subprocess_env
from ps_jax import torch_layout as ck
from ps_jax.config import PRESETS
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


def test_a_wide_state_dict_without_config_is_the_wide_preset():
    """An official-format file stores no config: the widths come from its shapes."""
    from ps_jax.config import PRESETS

    wide = PRESETS["tiny-wide"]
    state = {k: np.zeros(s, np.float32) for k, s in cv.torch_shapes(wide).items()}
    assert cv.infer_config(state) == wide
    assert cv.infer_config({k: np.zeros(s, np.float32) for k, s in cv.torch_shapes(PRESETS["tiny"]).items()}) \
        == PRESETS["tiny"]


def test_loading_compiles_nothing(tiny_dir):
    """Each tensor goes to the device as is: a jitted transpose per kernel shape (what
    jnp.asarray does with a transposed view) costs resident executable memory per shape."""
    state = cv.read_state_dict(tiny_dir / "promptstereo_tiny.safetensors")
    cfg = cv.infer_config(state)
    with count_compiles() as seen:
        params = cv.params_from_state_dict(state, cfg)
    leaves = jax.tree_util.tree_leaves(params)
    assert len(leaves) == 486 and all(isinstance(x, jax.Array) for x in leaves)
    assert seen == [], f"{len(seen)} compiles while loading 486 tensors"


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


def test_load_model_refuses_a_misfit_before_converting_anything(tiny_dir, tmp_path, monkeypatch):
    """load_model holds a .safetensors' tensors back until they are used, but checks
    every key and shape at once, from the header: a renamed and a mis-shaped tensor are
    refused by load_model itself, named with their shapes, before any conversion."""
    from safetensors.numpy import save_file

    import ps_jax

    state = dict(cv.read_state_dict(tiny_dir / "promptstereo_tiny.safetensors"))
    state["desc.1.weigth"] = state.pop("desc.1.weight")
    state["conf.1.bias"] = np.zeros((3,), np.float32)
    bad = tmp_path / "misfit.safetensors"
    save_file(state, str(bad), metadata={"format": "pt"})

    def convert(*a):
        raise AssertionError("a tensor was converted")

    monkeypatch.setattr(ck, "state_dict_to_params", convert)
    with pytest.raises(ck.CheckpointError) as e:
        ps_jax.load_model(bad, compilation_cache=False)
    msg = str(e.value)
    assert re.search(r"1 missing: desc\.1\.weight \(8, 16, 1, 1\)", msg), msg
    assert re.search(r"1 unexpected: desc\.1\.weigth \(8, 16, 1, 1\)", msg), msg
    assert re.search(r"conf\.1\.bias: checkpoint \(3,\), model expects \(1,\)", msg), msg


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
    from ps_jax.config import PRESETS, ViTConfig
    cfg = PRESETS["tiny"].replace(vit=ViTConfig(48, 12, 3, layers=(2, 5, 8, 11)))
    state = {k: np.zeros(s, np.float32) for k, s in cv.torch_shapes(cfg).items()}  # shapes are all it needs
    with pytest.raises(ck.CheckpointError, match="embed_dim 48.*pass a preset"):
        cv.infer_config(state)
    assert cv.infer_config(state, preset=cfg) == cfg


# ---------------------------------------------------------------------------
# failure behaviour: bad files give one line and exit 2, artefacts appear whole,
# loading refuses non-finite weights, contradicting configs and changed bytes

CONVERT = [sys.executable, str(ROOT / "convert" / "torch_to_flax.py")]


def _tiny_state(tiny_dir):
    return cv.read_state_dict(tiny_dir / "promptstereo_tiny.safetensors")


def _bad_inputs(tiny_dir, tmp_path):
    """name -> (file, text the one-line error must hold)."""
    import os
    from safetensors.numpy import save_file
    torch = pytest.importorskip("torch")
    state = _tiny_state(tiny_dir)
    raw = (tiny_dir / "promptstereo_tiny.safetensors").read_bytes()
    out = {}
    p = tmp_path / "truncated.safetensors"
    p.write_bytes(raw[: len(raw) // 2])
    out["truncated"] = (p, "not a readable .safetensors file")
    p = tmp_path / "renamed.safetensors"
    renamed = dict(state)
    renamed["classifier.weigth"] = renamed.pop("classifier.weight")
    save_file(renamed, str(p))
    out["renamed key"] = (p, "classifier.weight")
    p = tmp_path / "code.pth"
    torch.save({"w": torch.zeros(2), "hook": os.getcwd}, str(p))  # a global: weights_only refuses it
    out["refused pickle"] = (p, "weights_only=True) refuses")
    p = tmp_path / "picture.pth"
    p.write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(100))
    out["wrong type"] = (p, "not a")
    p = tmp_path / "nan.safetensors"
    nan = dict(state)
    nan["conf.1.bias"] = np.full_like(nan["conf.1.bias"], np.nan)
    save_file(nan, str(p))
    out["nan weight"] = (p, "non-finite values (NaN/inf) in 1 tensors: conf.1.bias")
    return out


@pytest.mark.parametrize("case", ["truncated", "renamed key", "refused pickle", "wrong type", "nan weight"])
def test_converter_bad_input_one_line_exit_2(tiny_dir, tmp_path, case):
    src, want = _bad_inputs(tiny_dir, tmp_path)[case]
    dst = tmp_path / "out"
    r = subprocess.run(CONVERT + [str(src), str(dst)], capture_output=True, text=True, timeout=300)
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2, r.stderr
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert want in lines[0] and src.name in lines[0], lines[0]
    assert not dst.exists() and not list(tmp_path.glob(".out.*"))


def test_infer_config_names_a_missing_key(tiny_dir):
    state = _tiny_state(tiny_dir)
    for key in ("classifier.weight", "fnet.mono_head.scratch.layer1_rn.weight", "stem.2.0.conv.weight"):
        with pytest.raises(ck.CheckpointError, match=re.escape(f"checkpoint lacks {key}")):
            cv.infer_config({k: v for k, v in state.items() if k != key})


def test_converter_refuses_existing_output(tiny_dir, tmp_path):
    dst = tmp_path / "w.safetensors"
    dst.write_bytes(b"user data")
    r = subprocess.run(CONVERT + [str(tiny_dir / "promptstereo_tiny.safetensors"), str(dst)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and "output exists" in r.stderr and dst.read_bytes() == b"user data"


def test_exports_atomic_with_normal_permissions(tiny_dir, tmp_path):
    import os
    params = cv.params_from_state_dict(_tiny_state(tiny_dir), cv.infer_config(_tiny_state(tiny_dir)))
    old = os.umask(0o022)
    try:
        for name in ("w.safetensors", "w.pth"):
            # a temporary file of a killed writer (pid 2**22+1 does not exist) and one of a live writer
            stale = tmp_path / f".{name}.{2**22 + 1}.abc123.tmp"
            live = tmp_path / f".{name}.{os.getpid()}.def456.tmp"
            stale.write_bytes(b"half")
            live.write_bytes(b"busy")
            cv.save_torch(tmp_path / name, params)
            assert (tmp_path / name).stat().st_mode & 0o777 == 0o644
            assert not stale.exists() and live.exists()
            live.unlink()
            again = cv.read_state_dict(tmp_path / name)
            assert set(again) == set(_tiny_state(tiny_dir))
        # a failing write leaves the previous file as it was and no temporary file
        before = (tmp_path / "w.pth").read_bytes()
        bad = {"a": {"kernel": np.full((2, 2), np.nan, np.float32)}}
        with pytest.raises(ck.CheckpointError, match="non-finite"):
            cv.save_torch(tmp_path / "w.pth", bad)
        assert (tmp_path / "w.pth").read_bytes() == before
        assert sorted(p.name for p in tmp_path.iterdir()) == ["w.pth", "w.safetensors"]
    finally:
        os.umask(old)


def test_converted_folder_appears_whole(tiny_dir, tmp_path, monkeypatch):
    state = _tiny_state(tiny_dir)
    cfg = cv.infer_config(state)
    params = cv.params_from_state_dict(state, cfg)
    dst = tmp_path / "conv"
    # a crash after params/ was written: nothing at dst, no hidden folder left
    def boom(path, text):
        raise OSError("disk full")
    monkeypatch.setattr(cv, "_write_synced", boom)
    with pytest.raises(OSError, match="disk full"):
        cv.save_orbax(dst, params, cfg)
    monkeypatch.undo()
    assert list(tmp_path.iterdir()) == []
    # what kill -9 leaves (a hidden build folder of a dead process) does not block the next conversion
    stale = tmp_path / f".conv.{2**22 + 1}.tmp"
    (stale / "params").mkdir(parents=True)
    cv.save_orbax(dst, params, cfg)
    assert not stale.exists() and sorted(p.name for p in tmp_path.iterdir()) == ["conv"]
    assert sorted(p.name for p in dst.iterdir()) == ["config.json", "params", "params.sha256"]
    got, got_cfg = cv.load_orbax(dst)
    assert got_cfg == cfg
    back = ck.params_to_state_dict(got)
    assert all(np.array_equal(back[k], state[k]) for k in state)


@pytest.fixture
def converted(tiny_dir, tmp_path):
    state = _tiny_state(tiny_dir)
    cfg = cv.infer_config(state)
    dst = tmp_path / "conv"
    cv.save_orbax(dst, cv.params_from_state_dict(state, cfg), cfg)
    return dst


def _edit_config(folder, **changes):
    import json
    d = json.loads((folder / "config.json").read_text())
    for k, v in changes.items():
        if k.startswith("vit."):
            d["vit"][k[4:]] = v
        else:
            d[k] = v
    (folder / "config.json").write_text(json.dumps(d))


@pytest.mark.parametrize("field,value,with_checksum,want", [
    ("vit.num_heads", 3, False, "vit.num_heads=3 does not divide vit.embed_dim=32"),
    ("vit.num_heads", 4, True, "num_heads"),  # divides 32: only the recorded config can tell
    ("vit.layers", [2, 5, 8, 30], False, "vit.layers=[2, 5, 8, 30] must be 4 increasing block indices"),
    ("vit.layers", [1, 5, 8, 11], True, "layers"),
    ("vit.ln_eps", -1.0, False, "vit.ln_eps=-1.0 must be a positive number"),
    ("vit.ln_eps", 1e-5, True, "ln_eps"),
    ("gwc_group", 8, False, "gwc_group=8 but the stored arrays give 4"),
    ("stem_dim", [8, 16, 24, 32, 48], False, "stem_dim=(8, 16, 24, 32, 48) but the stored arrays give"),
    ("vit.depth", 6, False, "vit.depth=6 but the stored arrays give 12"),
])
def test_load_validates_config_against_stored_arrays(converted, field, value, with_checksum, want):
    if not with_checksum:
        (converted / "params.sha256").unlink()  # a folder from before the checksum: the shapes decide
    _edit_config(converted, **{field: value})
    with pytest.raises(ck.CheckpointError, match=re.escape(want)):
        cv.load_orbax(converted)


def test_load_refuses_nan_weight_and_changed_bytes(converted, tiny_dir, tmp_path):
    import json
    import orbax.checkpoint as ocp
    state = _tiny_state(tiny_dir)
    cfg = cv.infer_config(state)
    # a NaN written behind the converter's back (orbax directly), no checksum to help
    nan = dict(state)
    nan["hnet.2.1.bias"] = nan["hnet.2.1.bias"].copy()
    nan["hnet.2.1.bias"][3] = np.inf
    folder = tmp_path / "nan"
    folder.mkdir()
    with ocp.StandardCheckpointer() as c:
        c.save(folder / "params", cv.params_from_state_dict(nan, cfg))
    (folder / "config.json").write_text(cv.config_to_json(cfg))
    with pytest.raises(ck.CheckpointError, match=r"non-finite values \(NaN/inf\) in 1 tensors: hnet\.2\.1\.bias \(1 of 32\)"):
        cv.load_orbax(folder)
    # the checksum itself: a different digest on record is detected
    rec = json.loads((converted / "params.sha256").read_text())
    assert rec["sha256"] == cv.params_sha256(cv.params_from_state_dict(state, cfg))
    (converted / "params.sha256").write_text(json.dumps({**rec, "sha256": "0" * 64}))
    with pytest.raises(ck.CheckpointError, match="params checksum differs"):
        cv.load_orbax(converted)
    (converted / "params.sha256").write_text(json.dumps(rec))
    cv.load_orbax(converted)
    # flipped bytes in the largest array file: refused (undecodable chunk or checksum)
    data = max((p for p in (converted / "params").rglob("*") if p.is_file()), key=lambda p: p.stat().st_size)
    raw = bytearray(data.read_bytes())
    for i in range(len(raw) // 2, len(raw) // 2 + 8):
        raw[i] ^= 0xFF
    data.write_bytes(bytes(raw))
    with pytest.raises(ck.CheckpointError, match="params checksum differs|do not read back|non-finite"):
        cv.load_orbax(converted)


def _traced_transposed_conv_keys(cfg):
    """The torch keys of every layers.ConvTranspose kernel the Flax init of cfg runs."""
    import flax.linen as nn

    from ps_jax.layers import ConvTranspose
    from ps_jax.model import flax_init
    from ps_jax.recurrent import RecurrentUnit

    found = set()

    def record(next_fun, args, kwargs, context):
        m = context.module
        if isinstance(m, ConvTranspose):
            root = m
            while root.parent is not None and isinstance(root.parent, nn.Module):
                root = root.parent
            # the model's tree nests the update block's params under "update_block"
            found.add((("update_block",) if isinstance(root, RecurrentUnit) else ()) + tuple(m.path))
        return next_fun(*args, **kwargs)

    with nn.intercept_methods(record):
        jax.eval_shape(flax_init(cfg), jax.random.PRNGKey(0))  # the modules must run: no cached trace
    return frozenset(ck.path_to_torch_key(p + ("kernel",)) for p in found)


# every variant at the tiny width, and one other width (the modules do not change with it)
@pytest.mark.parametrize("name", sorted(n for n in PRESETS if n.startswith("tiny")) + ["small"])
def test_transposed_conv_table_matches_the_model(name):
    """The layout table is every ConvTranspose the model runs, in every variant."""
    cfg = PRESETS[name]
    keys = ck.transposed_conv_keys()
    assert _traced_transposed_conv_keys(cfg) == keys
    ref = cv.reference_shapes(cfg)
    flat = {ck.path_to_torch_key(p): v for p, v in traverse_util.flatten_dict(ref).items()}
    assert keys <= set(flat) and all(k.endswith(".weight") for k in keys)
    if name == "tiny":  # the DPT resize layers are square (16 -> 16 and 32 -> 32 channels)
        square = {k for k in keys if flat[k].shape[-1] == flat[k].shape[-2]}
        assert {"fnet.stereo_head.resize_layers.0.weight", "fnet.mono_head.resize_layers.1.weight"} <= square
        assert len(keys) == 12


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


def test_check_same_weights_names_the_fields():
    from ps_jax import get_config

    cfg = get_config("tiny")
    cv.check_same_weights(cfg.replace(dtype="bfloat16", max_disp=64, unroll=True), cfg, "x.pth")  # runtime only
    with pytest.raises(ck.CheckpointError, match=r"x\.pth holds another model .*prompt_block: checkpoint \"merged\""):
        cv.check_same_weights(cfg.replace(prompt_block="merged"), cfg, "x.pth")


# --- SafetensorsState: tensor-by-tensor reads, equal to the library's reader ---
def test_safetensors_state_reads_what_the_library_reads(tmp_path):
    from safetensors.numpy import load_file, save_file
    rng = np.random.default_rng(0)
    import ml_dtypes

    tensors = {"a.weight": rng.normal(size=(3, 4, 5)).astype(np.float32),
               "b.bias": rng.normal(size=(7,)).astype(np.float16),
               "c": rng.normal(size=(2, 2)).astype(np.float64),
               "d": rng.normal(size=(4,)).astype(ml_dtypes.bfloat16),
               "e.num_batches_tracked": np.array(3, np.int64)}
    path = tmp_path / "x.safetensors"
    save_file(tensors, str(path), metadata={"k": "v"})
    state = cv.SafetensorsState(path)
    ref = load_file(str(path))
    assert sorted(state) == sorted(ref) and len(state) == 5
    for k in ref:
        got = state[k]
        assert got.dtype == np.float32 and got.shape == ref[k].shape
        np.testing.assert_array_equal(got, ref[k].astype(np.float32))
    with pytest.raises(KeyError):
        state["missing"]
    # read_state_dict gives the same mapping, checked for non-finite values
    assert sorted(cv.read_state_dict(path)) == sorted(ref)


def test_safetensors_state_module_prefix_and_damage(tmp_path):
    from safetensors.numpy import save_file
    w = np.ones((2, 3), np.float32)
    path = tmp_path / "ddp.safetensors"
    save_file({"module.x.weight": w, "module.y.bias": w[0]}, str(path))
    assert sorted(cv.SafetensorsState(path)) == ["x.weight", "y.bias"]
    bad = tmp_path / "cut.safetensors"
    bad.write_bytes(path.read_bytes()[:-8])
    with pytest.raises(ck.CheckpointError, match="cut.safetensors: not a readable .safetensors file"):
        cv.read_state_dict(bad)
    nan = tmp_path / "nan.safetensors"
    save_file({"x.weight": np.array([1.0, np.nan], np.float32)}, str(nan))
    with pytest.raises(ck.CheckpointError, match=r"non-finite values .* x\.weight \(1 of 2\)"):
        cv.read_state_dict(nan)
