"""Failure behaviour of training: undecodable samples, the command line, and the
train.py runs that must stop cleanly (SIGTERM during the first compile, a changed
config, a corrupt latest checkpoint, a diverged run).

The train.py runs share one persistent XLA cache; two step programs get compiled
(the normal lr and the diverging one), a few minutes on a 2-core CPU."""
from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import subprocess_env
from ps_jax import fileio
from train.data import readers
from ps_jax.datasets import DatasetError
from train.data.loader import Loader

ROOT = Path(__file__).resolve().parents[1]
TRAIN = [sys.executable, str(ROOT / "train" / "train.py")]


# ---------------------------------------------------------------------------
# a sample that fails to decode


def _sceneflow_tree(root, n=6, h=16, w=24):
    rng = np.random.default_rng(0)
    for i in range(n):
        rel = f"frames_finalpass/TRAIN/A/{i:04d}/left/0001.png"
        for side in ("left", "right"):
            fileio.write_png(root / rel.replace("left", side), rng.integers(0, 256, (h, w, 3), dtype=np.uint8))
        fileio.write_pfm(root / rel.replace("frames_finalpass", "disparity").replace(".png", ".pfm"),
                       rng.uniform(1, 8, (h, w)).astype(np.float32))
    return readers.sceneflow(str(root))


def test_undecodable_sample_is_named_and_skipped_the_same_way_on_resume(tmp_path, capfd):
    samples = _sceneflow_tree(tmp_path)
    broken = samples[3]
    Path(broken.left).write_bytes(b"\x89PNG\r\n\x1a\n" + b"\0" * 20)  # a truncated PNG
    ds = readers.FileDataset(samples)
    with pytest.raises(DatasetError, match=f"left {broken.left}"):
        ds[3]
    make = lambda **kw: Loader(ds, None, 2, seed=4, workers=0, process_index=0, process_count=1, **kw)
    loader = make()
    batches = [next(loader) for _ in range(6)]  # 2 epochs of 3 steps: sample 3 comes up twice
    err = capfd.readouterr().err
    # the prefetch thread may already have read past step 5: count the consumed steps only
    hits = [l for l in err.splitlines() if re.match(r"step [0-5] slot \d+: skipped sample 3:", l)]
    assert len(hits) == 2 and all(str(broken.left) in l for l in hits), err
    used = np.concatenate([b["index"] for b in batches])
    assert 3 not in used and 4 in used  # replaced by the next index, which decodes
    # a resume at each step gives the same batches: the bad sample does not stop it
    for t in range(6):
        again = next(make(state={"step": t}))
        assert all(np.array_equal(again[k], batches[t][k]) for k in batches[t]), t
    capfd.readouterr()
    # a dataset where nothing decodes is an error naming the step, not an endless loop
    for s in samples:
        Path(s.right).write_bytes(b"")
    with pytest.raises(RuntimeError, match="fail to decode"):
        next(make())


# ---------------------------------------------------------------------------
# the command line


def test_unknown_config_lists_known_ones():
    r = subprocess.run(TRAIN + ["--config", "nope"], capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr.strip() == "train.py: unknown config 'nope'; known: sceneflow, tiny-real, tiny-real-backbone, tiny-real-backbone2, tiny-real-large, tiny-real-mono, tiny-synthetic, tiny-wide, tiny-wide-big, tiny-wide-edges, tiny-wide-edges-strong, tiny-wide-far, tiny-wide-floor, tiny-wide-holes, tiny-wide-large, tiny-wide-mix, tiny-wide-nofusion, tiny-wide-scaled, tiny-wide-settle, tiny-wider, tiny-wider-dense, tiny-wider-dense-settle, tiny-wider-dense-settle2, tiny-wider-dense-settle3, tiny-wider-dense-settle4, tiny-wider-dense-settle5, tiny-wider-gpu, tiny-wider-plain, tiny-wider-plain2, tiny-wider-plain3, tiny-wider-settle, tiny-wider-settle2, unlimited"


def test_help_lists_the_fields_and_overrides_parse():
    from train.train import parse_args

    import dataclasses

    from train.configs.base import TrainConfig

    r = subprocess.run(TRAIN + ["--config", "tiny-synthetic", "--help"], capture_output=True, text=True,
                       timeout=300, cwd=ROOT, env=dict(os.environ, COLUMNS="100"))
    assert r.returncode == 0
    for field in ("--total_steps", "--crop INT INT", "--max_nonfinite_steps", "--allow_config_change", "--roots"):
        assert field in r.stdout, field
    # every field has a help text of its own (a comment is not borrowed from a field above)
    helps, name = {}, None
    for line in r.stdout.splitlines():
        body = line.strip("│ ").strip()
        m = re.match(r"--(\w+)\s*(.*)", body)
        if m:
            name, body = m.group(1), re.sub(r"^(\{[^}]*\}\|)?[A-Z\[\] .{},|]+(?=\s|$)", "", m.group(2))
            helps[name] = ""
        if name is not None and body and not body.startswith("--"):
            helps[name] = (helps[name] + " " + body).strip()
    texts = {k: re.sub(r"\(default:.*", "", v, flags=re.S).strip() for k, v in helps.items()}
    fields = [f.name for f in dataclasses.fields(TrainConfig)]
    assert set(fields) <= set(texts)
    assert all(texts[f] for f in fields), [f for f in fields if not texts[f]]
    shared = [f for f in fields if [g for g in fields if texts[g] == texts[f]] != [f]]
    assert not shared, {f: texts[f] for f in shared}
    tc = parse_args(["--config", "sceneflow", "--roots.sceneflow=/d/SF", "--crop", "64", "128", "--lr=1e-3",
                     "--export=none", "--stop_disp_grad=false", "--remat", "yes", "--tensorboard=0"])
    assert tc.roots == {"sceneflow": "/d/SF"} and tc.crop == (64, 128) and tc.lr == 1e-3
    assert tc.export is None and tc.stop_disp_grad is False and tc.remat is True and tc.tensorboard is False
    assert tc.ckpt_dir == "runs/sceneflow/checkpoints"  # {name} filled in


@pytest.mark.parametrize("change,message", [
    (dict(mono_loss=0.1, detach_backbone=True), "--mono_loss needs --detach_backbone False"),
    (dict(mono_loss=0.1, detach_backbone=False, freeze=("fnet/mono_head",)), "--freeze holds fnet/mono_head"),
    (dict(mono_loss=0.1, detach_backbone=False, freeze=("fnet",)), "--freeze holds fnet/mono_head"),
    (dict(mono_loss=-1.0, detach_backbone=False), "finite weight >= 0"),
    (dict(mono_loss=float("nan"), detach_backbone=False), "finite weight >= 0"),
    (dict(mono_loss=0.1, detach_backbone=False, mono_bias=float("inf")), "--mono_bias must be finite"),
])
def test_a_mono_loss_the_head_cannot_learn_from_is_refused(change, message):
    import dataclasses

    from train.configs.tiny_real_backbone import CONFIG
    from train.train import RunError, check_mono_loss, run

    tc = dataclasses.replace(CONFIG, **change)
    with pytest.raises(RunError, match=re.escape(message)) as e:
        run(tc)  # refused before any folder, data or compile
    assert e.value.code == 2
    check_mono_loss(dataclasses.replace(CONFIG, mono_loss=0.1))  # the backbone recipe trains the mono head
    check_mono_loss(dataclasses.replace(CONFIG, detach_backbone=True))  # no mono loss: nothing to check


@pytest.mark.parametrize("change,message", [
    (dict(edge_loss=-0.5), "--edge_loss must be a finite weight >= 0, got -0.5"),
    (dict(edge_loss=float("inf")), "--edge_loss must be a finite weight >= 0, got inf"),
    (dict(edge_loss=2.0, edge_radius=0), "--edge_radius must be a whole number of px >= 1, got 0"),
])
def test_a_bad_jump_band_weight_is_refused(change, message):
    import dataclasses

    from train.configs.tiny_wide_edges import CONFIG
    from train.train import RunError, check_edge_loss, run

    with pytest.raises(RunError, match=re.escape(message)) as e:
        run(dataclasses.replace(CONFIG, **change))  # refused before any folder, data or compile
    assert e.value.code == 2
    check_edge_loss(CONFIG)  # the recipe's own: 2 within 16 px
    check_edge_loss(dataclasses.replace(CONFIG, edge_loss=0.0, edge_radius=0))  # no weight: the radius is unread


def test_a_dead_mono_head_stops_the_first_step():
    """The step reports the share of live mono-depth pixels; 0 with a mono loss stops
    the run (exit 2, before any save) and names --mono_bias."""
    import dataclasses

    from train.configs.tiny_real_backbone import CONFIG
    from train.train import RunError, check_mono_live

    tc = dataclasses.replace(CONFIG, mono_loss=0.5)
    with pytest.raises(RunError, match=r"step 1: the mono head's depth is 0 on every pixel.*--mono_bias 1") as e:
        check_mono_live(tc, 1, {"loss": 3.0, "mono": 1.0, "mono_live": 0.0})
    assert e.value.code == 2
    check_mono_live(tc, 1, {"mono": 0.8, "mono_live": 0.01})  # one live pixel is a gradient
    check_mono_live(CONFIG, 1, {"loss": 3.0})  # no mono loss: nothing to check


def test_set_mono_bias_changes_that_leaf_only():
    from ps_jax import get_config
    from ps_jax.model import init_params
    from ps_jax.tree import flatten
    from train.train import RunError, set_mono_bias

    params = init_params(get_config("tiny"), 0)
    before, after = flatten(params), flatten(set_mono_bias(params, 1.0))
    key = ("fnet", "mono_head", "scratch", "output_conv2_2", "bias")
    assert set(before) == set(after)
    np.testing.assert_array_equal(after[key], np.ones_like(before[key]))
    assert all(np.array_equal(before[k], after[k]) for k in before if k != key)
    with pytest.raises(RunError, match="no fnet/mono_head/scratch/output_conv2_2/bias"):
        set_mono_bias({"fnet": {}}, 1.0)


def test_widen_grows_the_default_weights_and_refuses_another_model():
    """--widen loads the init (the tiny default weights) with its own stored config and embeds it in the preset;
    a preset that differs in more than the widths is refused, naming the fields."""
    import dataclasses

    from ps_jax import get_config
    from ps_jax.model import param_shapes
    from ps_jax.tree import flatten
    from train.configs.base import TrainConfig
    from train.train import EX_USAGE, RunError, build_params

    init = str(Path(__file__).resolve().parents[1] / "train" / "init" / "ps_jax_tiny_real_backbone2.safetensors")
    tc = TrainConfig(preset="tiny-wide", init=init, widen=True)
    mcfg = get_config("tiny-wide").replace(max_disp=128)
    got = {k: v.shape for k, v in flatten(build_params(tc, mcfg)).items()}
    assert got == {k: v.shape for k, v in flatten(param_shapes(mcfg)).items()}
    with pytest.raises(RunError, match=r"--widen: .* -> small: .*differ in .*features") as e:
        build_params(dataclasses.replace(tc, preset="small"), get_config("small"))
    assert e.value.code == EX_USAGE
    with pytest.raises(RunError, match="--widen grows the --init checkpoint, and there is none"):
        build_params(dataclasses.replace(tc, init=None), mcfg)

def test_init_variant_carries_the_shared_tensors_over_and_refuses_another_width():
    """--init_variant: an "aif" checkpoint into the "none" variant keeps every tensor both have
    bit for bit and drops the confidence head; the other way the head is the fresh init;
    another width is refused, naming the tensor and both shapes."""
    import dataclasses

    from ps_jax import convert, get_config
    from ps_jax.model import init_params
    from ps_jax.tree import flatten
    from train.configs.base import TrainConfig
    from train.train import EX_USAGE, RunError, build_params
    from train.variant import carry_over

    init = str(ROOT / "train" / "init" / "ps_jax_tiny_wide_big_mean.safetensors")
    src = flatten(convert.load_params(init)[0])
    tc = TrainConfig(preset="tiny-wide-nofusion", init=init, init_variant=True)
    carried = build_params(tc, get_config("tiny-wide-nofusion").replace(max_disp=160))
    got = flatten(carried)
    conf = {k for k in src if k[0].startswith("conf_")}
    assert conf and set(got) == set(src) - conf
    assert all(np.array_equal(got[k], src[k]) for k in got)
    with pytest.raises(RunError, match=r"--init_variant and --widen are two ways"):
        build_params(dataclasses.replace(tc, widen=True), get_config("tiny-wide-nofusion"))
    with pytest.raises(RunError, match=r"--init_variant: .* -> tiny: the checkpoint is another width.*"
                                       r"desc_1/kernel: checkpoint \(1, 1, 32, 16\), variant \(1, 1, 16, 8\)") as e:
        build_params(dataclasses.replace(tc, preset="tiny"), get_config("tiny").replace(fusion="none"))
    assert e.value.code == EX_USAGE

    back, report = carry_over(carried, init_params(get_config("tiny-wide"), 7))
    fresh = flatten(init_params(get_config("tiny-wide"), 7))
    back = flatten(back)
    assert report == {"dropped": [], "new": sorted("/".join(k) for k in conf)}
    assert all(np.array_equal(back[k], fresh[k]) for k in conf)
    assert all(np.array_equal(back[k], src[k]) for k in got)


def test_config_changes_name_each_field():
    from train.train import config_changes

    old = {"batch": 2, "crop": [64, 128], "lr": 1e-3, "seed": 1, "total_steps": 4, "workers": 0, "ckpt_dir": "a"}
    new = dict(old, batch=4, crop=[64, 96], lr=2e-3, seed=2, total_steps=8, workers=3, ckpt_dir="b")
    assert config_changes(old, new) == ["batch: 2 -> 4", "crop: [64, 128] -> [64, 96]", "lr: 0.001 -> 0.002",
                                        "seed: 1 -> 2", "total_steps: 4 -> 8"]  # workers, ckpt_dir: same run
    assert config_changes(old, old) == []
    assert config_changes({"a": 1}, {}) == ['a: 1 -> "<absent>"']
    # a field newer than the checkpoint counts only when it leaves its default
    assert config_changes(old, dict(old, synth_style="basic", max_disp=None)) == []
    assert config_changes(old, dict(old, synth_style="real")) == ['synth_style: "<absent>" -> "real"']


# ---------------------------------------------------------------------------
# train.py runs


def _cmd(run_dir, *extra, steps=4):
    return TRAIN + ["--config", "tiny-synthetic", f"--total_steps={steps}", "--crop", "64", "128",
                    "--synth_size", "80", "160", "--synth_max_disp=20", "--synth_photos=none", "--batch=2",
                    "--train_iters=2", "--workers=0", "--ckpt_every=2", "--keep=3", "--val_synthetic=0",
                    f"--ckpt_dir={run_dir}/ck", f"--log_dir={run_dir}", "--export=none", "--tensorboard=False",
                    *extra]


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    cache = tmp_path_factory.mktemp("xla_cache")
    return subprocess_env(True, JAX_COMPILATION_CACHE_DIR=str(cache), JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0",
                          JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES="-1")


def _steps(ck):
    return sorted(int(p.name) for p in Path(ck).iterdir() if p.name.isdigit())


def _rows(run_dir):
    path = Path(run_dir) / "metrics.jsonl"
    return [json.loads(l) for l in path.read_text().splitlines()] if path.exists() else []


@pytest.fixture(scope="module")
def finished(tmp_path_factory, env):
    """A completed 4-step run (checkpoints 2 and 4)."""
    run = tmp_path_factory.mktemp("finished")
    r = subprocess.run(_cmd(run), env=env, cwd=ROOT, capture_output=True, text=True, timeout=1200)
    assert r.returncode == 0, r.stderr[-3000:]
    assert _steps(run / "ck") == [2, 4] and [x["step"] for x in _rows(run)] == [1, 2, 3, 4]
    return run


@pytest.mark.slow  # train.py subprocesses that compile a training step
def test_sigterm_during_the_first_compile_exits_75_at_once(tmp_path):
    run = tmp_path / "run"
    env = subprocess_env()  # XLA's default compile (over a minute here); nothing to cache
    p = subprocess.Popen(_cmd(run, steps=50), env=env, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True)
    lines = []
    for line in p.stdout:  # the startup line is printed just before the first step (and its compile)
        lines.append(line)
        if "trainable params" in line:
            break
    assert p.poll() is None, "".join(lines) + p.stderr.read()
    t = time.time()
    p.send_signal(signal.SIGTERM)
    out, err = p.communicate(timeout=300)
    waited = time.time() - t
    out = "".join(lines) + out
    print(f"exited {waited:.1f} s after SIGTERM")
    assert p.returncode == 75, err[-3000:]
    assert "saved step" not in out and "signal 15: before the first step, nothing to save, exiting (75)" in out
    assert waited < 30  # the first step's compile alone takes 70-100 s here
    assert not (run / "ck").exists() or _steps(run / "ck") == []
    assert _rows(run) == []


@pytest.mark.slow  # train.py subprocesses that compile a training step
def test_resume_with_a_changed_config_is_refused(finished, env):
    before = sorted(p.name for p in (finished / "ck").iterdir()), _rows(finished)
    r = subprocess.run(_cmd(finished, "--batch=4", "--crop", "64", "96", "--seed=1", "--lr=1e-3", steps=6),
                       env=env, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode == 2, r.stderr[-3000:]
    line = r.stderr.strip()
    assert len(line.splitlines()) == 1 and "Traceback" not in line
    for change in ("batch: 2 -> 4", "crop: [64, 128] -> [64, 96]", "lr: 0.0004 -> 0.001", "seed: 666 -> 1",
                   "total_steps: 4 -> 6", "--allow_config_change True"):
        assert change in line, change
    assert "holds step 4 of another run" in line
    assert (sorted(p.name for p in (finished / "ck").iterdir()), _rows(finished)) == before


def _truncate_state(step_dir):
    for f in (step_dir / "state").rglob("*"):
        if f.is_file() and f.parent.name == "d":
            with open(f, "r+b") as fh:
                fh.truncate(f.stat().st_size // 2)


@pytest.mark.slow  # train.py subprocesses that compile a training step
def test_corrupt_latest_checkpoint_falls_back_to_the_previous(finished, tmp_path, env):
    run = tmp_path / "run"
    shutil.copytree(finished, run)
    (run / "metrics.jsonl").unlink()
    _truncate_state(run / "ck" / "4")
    r = subprocess.run(_cmd(run), env=env, cwd=ROOT, capture_output=True, text=True, timeout=1200)
    assert r.returncode == 0, r.stderr[-3000:]
    fallback = [l for l in r.stdout.splitlines() if "is unreadable" in l]
    assert len(fallback) == 1 and f"checkpoint 4 in {run / 'ck'}" in fallback[0], r.stdout
    assert "resuming from step 2" in fallback[0] and "4.corrupt" in fallback[0]
    assert f"resumed from {run}/ck at step 2" in r.stdout
    assert [x["step"] for x in _rows(run)] == [3, 4]
    # the redone steps equal the original run's bitwise: same program, same state and batches
    want = {x["step"]: x["loss"] for x in _rows(finished)}
    assert all(x["loss"] == want[x["step"]] for x in _rows(run))
    assert _steps(run / "ck") == [2, 4] and (run / "ck" / "4.corrupt").is_dir()


@pytest.mark.slow  # train.py subprocesses that compile a training step
def test_diverged_run_stops_with_the_last_good_checkpoint_intact(finished, tmp_path, env):
    """Resumed with lr=inf every update is non-finite: each is skipped and logged, the
    second in a row stops the run with exit 3 and nothing saved after step 4."""
    from train.checkpoints import Checkpointer

    run = tmp_path / "run"
    shutil.copytree(finished, run)
    r = subprocess.run(_cmd(run, "--lr=inf", "--max_nonfinite_steps=2", "--allow_config_change=True", steps=8),
                       env=env, cwd=ROOT, capture_output=True, text=True, timeout=1200)
    assert r.returncode == 3, r.stdout[-2000:] + r.stderr[-3000:]
    assert "resuming with a changed config: lr: 0.0004 -> Infinity; total_steps: 4 -> 8" in r.stdout
    skips = [l for l in r.stderr.splitlines() if "update skipped" in l]
    assert [l.split(":")[0] for l in skips] == ["step 5", "step 6"] and "(2 in a row, 2 in this run)" in skips[1]
    last = r.stderr.strip().splitlines()[-1]
    assert last.startswith("train.py: stopping at step 6: 2 non-finite steps in a row (max_nonfinite_steps=2)")
    assert "nothing saved after step 4" in last
    assert _steps(run / "ck") == [2, 4]  # step 6 (a checkpoint step) was not saved
    # checkpoint 4 is the finished run's, whole, finite and loadable
    ck = Checkpointer(run / "ck", async_save=False)
    _, meta = ck.latest_meta()
    ck.close()
    assert meta["config"]["lr"] == 4e-4
    orig, copy = finished / "ck" / "4", run / "ck" / "4"
    assert all((copy / f.relative_to(orig)).read_bytes() == f.read_bytes() for f in orig.rglob("*") if f.is_file())


@pytest.mark.slow  # train.py subprocesses that compile a training step
def test_stop_step_ends_a_sitting_and_the_next_one_finishes_the_same_run(finished, tmp_path, env):
    """--stop_step=3 saves step 3 and exits 0 without exporting; running again without it
    resumes there and ends with the losses of the uninterrupted run, bitwise."""
    run = tmp_path / "run"
    r = subprocess.run(_cmd(run, "--stop_step=3", f"--export={run}/final.safetensors"), env=env, cwd=ROOT,
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "stopped at step 3 (stop_step 3; the schedule runs to 4): saved" in r.stdout
    assert _steps(run / "ck") == [2, 3] and not (run / "final.safetensors").exists()
    r = subprocess.run(_cmd(run, f"--export={run}/final.safetensors"), env=env, cwd=ROOT, capture_output=True,
                       text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "resumed from" in r.stdout and "at step 3" in r.stdout and "changed config" not in r.stdout
    assert (run / "final.safetensors").is_file()
    assert [(x["step"], x["loss"]) for x in _rows(run)] == [(x["step"], x["loss"]) for x in _rows(finished)]
