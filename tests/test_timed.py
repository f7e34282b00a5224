"""train/timed.py: a schedule sized to a wall-clock budget. The planning arithmetic, then
whole timed runs against tests/standin_train.py (train.py's command line, metrics rows,
checkpoints, SIGTERM and export, without a model), so each takes seconds."""
from __future__ import annotations

import json
import math
import sys
import tarfile
import time
from pathlib import Path

import pytest

from conftest import subprocess_env
from train.timed import main, plan_steps, probe_figures

ROOT = Path(__file__).resolve().parents[1]
STANDIN = [sys.executable, str(ROOT / "tests" / "standin_train.py")]


def test_plan_steps_fits_the_measured_rate_into_what_is_left():
    assert plan_steps(2.0, 100.0, 20.0, 10.0, 0.9) == 126  # floor(0.9 * 2 * 70)
    assert plan_steps(0.03, 7200.0, 300.0, 120.0, 1.0) == 203  # a 2-hour CPU sitting
    assert plan_steps(2.0, 25.0, 20.0, 10.0) == 0  # nothing fits: never negative
    for rate in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(ValueError, match="positive number of steps/s"):
            plan_steps(rate, 100.0, 1.0, 1.0)
    for margin in (0.0, 1.5):
        with pytest.raises(ValueError, match=r"margin must be in \(0, 1\]"):
            plan_steps(1.0, 100.0, 1.0, 1.0, margin)


def test_probe_figures_take_the_rate_after_the_first_step():
    rows = [{"step": 1, "loss": 3.0, "steps_per_s": 0.0}, {"step": 1, "val/mean_epe": 2.0},
            {"step": 2, "loss": 2.0, "steps_per_s": 1.5}, {"step": 3, "loss": 1.0, "steps_per_s": 1.8},
            {"step": 5, "loss": 1.0, "steps_per_s": 2.0}]
    rate, startup = probe_figures(rows, 10.0)
    assert rate == 2.0 and startup == pytest.approx(8.0)  # 4 steps after the first took 2 s of the 10
    with pytest.raises(ValueError, match="the probe logged 2 steps: too few to measure a rate"):
        probe_figures(rows[:3], 10.0)


def _args(tmp_path, budget, *extra):
    return ["--config", "tiny-synthetic", f"--budget={budget}", "--probe-steps=5", "--tail=2", "--grace=3",
            f"--out={tmp_path}/out", *extra, f"--ckpt_dir={tmp_path}/ck", f"--log_dir={tmp_path}/log",
            f"--export={tmp_path}/run/final.safetensors", "--val_synthetic=0"]


def _run(tmp_path, monkeypatch, budget, *extra, **timing):
    monkeypatch.setenv("STANDIN_TRAIN", json.dumps(timing))
    for k, v in subprocess_env().items():
        monkeypatch.setenv(k, v)
    t0 = time.time()
    rc = main(_args(tmp_path, budget, *extra), train=STANDIN)
    return rc, time.time() - t0


def _plan(tmp_path):
    return json.loads((tmp_path / "out" / "plan.json").read_text())


@pytest.mark.slow  # runs subprocesses
def test_a_timed_run_plans_from_the_probe_and_finishes_inside_the_budget(tmp_path, monkeypatch):
    rc, wall = _run(tmp_path, monkeypatch, 30, startup=0.5, rate=20.0)
    plan = _plan(tmp_path)
    assert rc == 0 and plan["exit_status"] == 0 and plan["exported"] and wall < 30
    n = plan["total_steps"]
    assert n == plan_steps(plan["steps_per_s"], plan["left_s"], plan["startup_s"], 2.0, 0.9) and n >= 50
    assert 10.0 < plan["steps_per_s"] < 21.0  # the stand-in's 20 steps/s, less any load
    assert plan["startup_s"] > 0.5  # its sleep, the interpreter and the config's parse
    rows = [json.loads(l) for l in (tmp_path / "out" / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows] == list(range(1, n + 1))  # the run proper only: the probe kept apart
    assert (tmp_path / "out" / "final.safetensors").read_bytes() == b"weights after %d steps" % n
    assert not (tmp_path / "out" / "checkpoints.tar").exists()


@pytest.mark.slow  # runs subprocesses
def test_a_run_slower_than_its_probe_is_stopped_before_the_budget_with_its_checkpoint_kept(tmp_path, monkeypatch):
    rc, wall = _run(tmp_path, monkeypatch, 20, startup=0.5, rate=20.0, main_rate=5.0)
    plan = _plan(tmp_path)
    assert rc == 75 and plan["exit_status"] == 75 and not plan["exported"]
    assert 17 - 1 < wall < 20  # SIGTERM at budget - grace, the save well inside the grace
    assert not (tmp_path / "out" / "final.safetensors").exists()
    with tarfile.open(tmp_path / "out" / "checkpoints.tar") as t:
        saved = [int(Path(m.name).name) for m in t.getmembers() if Path(m.name).parent.name == "ck"]
    assert len(saved) == 1 and 0 < saved[0] < plan["total_steps"]


@pytest.mark.slow  # runs subprocesses
def test_a_budget_that_holds_too_few_steps_starts_nothing(tmp_path, monkeypatch, capsys):
    rc, _ = _run(tmp_path, monkeypatch, 8, "--min-steps=1000", startup=0.5, rate=20.0)
    plan = _plan(tmp_path)
    assert rc == 2 and plan["exit_status"] == 2 and plan["total_steps"] < 1000
    assert "fewer than --min-steps 1000): not starting" in capsys.readouterr().err
    assert not (tmp_path / "log").exists() and not (tmp_path / "out" / "metrics.jsonl").exists()


def test_a_used_checkpoint_folder_or_a_planned_field_is_refused_before_any_run(tmp_path, monkeypatch, capsys):
    (tmp_path / "ck" / "40").mkdir(parents=True)
    rc, wall = _run(tmp_path, monkeypatch, 60)
    assert rc == 2 and wall < 30 and not (tmp_path / "out").exists()
    assert f"{tmp_path / 'ck'} already holds checkpoints" in capsys.readouterr().err
    for field in ("--total_steps=100", "--stop_step", "--total_steps"):
        with pytest.raises(SystemExit) as e:
            main(_args(tmp_path, 60, field), train=STANDIN)
        assert e.value.code == 2
        assert "--total_steps and --stop_step are what this plans" in capsys.readouterr().err
