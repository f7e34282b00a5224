"""Train for a wall-clock budget: one whole OneCycle schedule sized to the measured step rate.

``python -m train.timed --config NAME --budget SECONDS [--out DIR] [--probe-steps N] [--tail S]
[--margin F] [train.py's --field value ...]``

Accelerator time often comes in minutes, and a schedule's length is fixed before
step 0 (OneCycle's phases are constants of the compiled step). So a probe of the same run
(its own temporary folders, ``stop_step`` N, no validation, no export) measures the steps
per second after the compile and how long everything else took (start-up, compile, the
first step, a save); the run proper then gets

    total_steps = floor(margin * rate * (budget left - that start-up - tail))

where ``tail`` covers its validation and export. A watchdog sends SIGTERM ``--grace``
seconds before the budget ends, so an overrun leaves a resumable checkpoint (train.py saves
on SIGTERM and exits 75) rather than nothing: rerun ``train.py`` with the ``total_steps``
of ``plan.json`` to finish it. With ``--out``, ``plan.json`` (rate, start-up, steps, exit
status), the run's ``metrics.jsonl`` and its export (``final.safetensors``) are copied there,
each whole or not at all; a run stopped before its export leaves ``checkpoints.tar`` (the
checkpoint folder) there instead. The checkpoint folder must start empty.

Exit status: train.py's (0 done, 2 bad command line or config, 3 diverged, 75 preempted);
2 too when the checkpoint folder is not empty or the budget cannot hold ``--min-steps``
steps after the probe.
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import signal
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from ps_jax import fileio  # noqa: E402

TRAIN = [sys.executable, str(Path(__file__).resolve().parent / "train.py")]
EX_USAGE = 2
_NEVER = 10**9  # a step count no probe reaches: no validation, no schedule end


def plan_steps(rate, left_s, startup_s, tail_s, margin=0.9):
    """The schedule length that fits: ``rate`` steps/s over the seconds ``left_s`` leaves
    after the run's ``startup_s`` and ``tail_s``, times ``margin`` (<= 0 when none fit)."""
    if not (rate > 0 and math.isfinite(rate)):
        raise ValueError(f"step rate must be a positive number of steps/s, not {rate}")
    if not 0 < margin <= 1:
        raise ValueError(f"margin must be in (0, 1], not {margin}")
    return max(int(math.floor(margin * rate * (left_s - startup_s - tail_s))), 0)


def probe_figures(rows, wall_s):
    """(steps/s, start-up s) from a probe's metrics.jsonl rows and its wall time: the rate is
    train.py's own over the steps after the first (which holds the compile)."""
    steps = [r for r in rows if "loss" in r]
    if len(steps) < 3 or steps[-1].get("steps_per_s", 0) <= 0:
        raise ValueError(f"the probe logged {len(steps)} steps: too few to measure a rate (need 3)")
    rate = float(steps[-1]["steps_per_s"])
    done = steps[-1]["step"] - steps[0]["step"]
    return rate, max(wall_s - done / rate, 0.0)


def _rows(path):
    path = Path(path)
    return [json.loads(l) for l in path.read_text().splitlines() if l.strip()] if path.exists() else []


def _wait(proc, deadline, grace):
    """Wait for ``proc``; at ``deadline`` SIGTERM it (it saves and exits 75), SIGKILL after ``grace``."""
    try:
        return proc.wait(timeout=max(deadline - time.time(), 1.0))
    except subprocess.TimeoutExpired:
        print(f"timed: the budget is ending: SIGTERM to train.py (pid {proc.pid})", flush=True)
        proc.send_signal(signal.SIGTERM)
    try:
        return proc.wait(timeout=grace)
    except subprocess.TimeoutExpired:
        proc.kill()
        return proc.wait()


def _copy(src, out):
    """Copy ``src`` into folder ``out``, whole or not at all."""
    with open(src, "rb") as f, fileio.atomic_write(Path(out) / Path(src).name) as g:
        shutil.copyfileobj(f, g)


def _tar(folder, out):
    with fileio.atomic_write(Path(out) / "checkpoints.tar") as f, tarfile.open(fileobj=f, mode="w") as t:
        t.add(folder, arcname=Path(folder).name)


def parse(argv):
    p = argparse.ArgumentParser(prog="python -m train.timed", description=__doc__.split("\n\n")[0],
                                allow_abbrev=False)
    p.add_argument("--config", required=True, help="a train/configs/ name, as train.py takes")
    p.add_argument("--budget", type=float, required=True, help="seconds for probe and run together")
    p.add_argument("--out", help="folder for plan.json, metrics.jsonl, final.safetensors (checkpoints.tar)")
    p.add_argument("--probe-steps", type=int, default=20, help="steps the probe runs (>= 3)")
    p.add_argument("--tail", type=float, default=90.0, help="seconds kept for the run's validation and export")
    p.add_argument("--grace", type=float, default=45.0, help="seconds between SIGTERM and the budget's end")
    p.add_argument("--margin", type=float, default=0.9, help="share of the measured rate planned on")
    p.add_argument("--min-steps", type=int, default=10, help="fewer planned steps than this: refuse")
    args, rest = p.parse_known_args(argv)
    if args.probe_steps < 3:
        p.error(f"--probe-steps must be at least 3, not {args.probe_steps}")
    if any(a == "--total_steps" or a.startswith("--total_steps=") or a.startswith("--stop_step") for a in rest):
        p.error("--total_steps and --stop_step are what this plans; leave them out")
    return args, rest


def main(argv=None, train=TRAIN):
    """Probe, plan, run; ``train`` is the train.py command line's start."""
    t0 = time.time()
    args, rest = parse(sys.argv[1:] if argv is None else argv)
    from train.train import RunError, parse_args

    try:
        tc = parse_args(["--config", args.config, *rest])  # refuses a bad override before any compute
    except RunError as e:
        print(f"timed: {e}", file=sys.stderr)
        return e.code
    ck = Path(tc.ckpt_dir)
    if ck.is_dir() and any(ck.iterdir()):  # train.py would resume it, with another schedule length
        print(f"timed: {ck} already holds checkpoints: a timed run starts afresh (move it away), and a "
              "stopped one goes on with train.py and the total_steps of its plan.json", file=sys.stderr)
        return EX_USAGE
    deadline = t0 + args.budget - args.grace
    with tempfile.TemporaryDirectory(prefix="timed-probe-") as probe:
        cmd = train + ["--config", args.config, *rest, f"--total_steps={_NEVER}", f"--stop_step={args.probe_steps}",
                       f"--val_every={_NEVER}", f"--ckpt_every={_NEVER}", f"--ckpt_dir={probe}/ck",
                       f"--log_dir={probe}", "--export=none", "--tensorboard=False"]
        start = time.time()
        rc = _wait(subprocess.Popen(cmd), deadline, args.grace)
        wall = time.time() - start
        if rc != 0:
            print(f"timed: the probe ended with exit status {rc}", file=sys.stderr)
            return rc
        try:
            rate, startup = probe_figures(_rows(Path(probe) / "metrics.jsonl"), wall)
        except ValueError as e:
            print(f"timed: {e}", file=sys.stderr)
            return EX_USAGE
    left = deadline - time.time()
    steps = plan_steps(rate, left, startup, args.tail, args.margin)
    # the figures unrounded: total_steps is plan_steps of them
    plan = {"config": args.config, "overrides": rest, "budget_s": args.budget, "probe_steps": args.probe_steps,
            "probe_wall_s": round(wall, 1), "steps_per_s": rate, "startup_s": startup, "left_s": left,
            "tail_s": args.tail, "margin": args.margin, "total_steps": steps}
    print(f"timed: {rate:.3f} steps/s after a {startup:.0f} s start-up; {left:.0f} s left: "
          f"total_steps={steps}", flush=True)
    if steps < args.min_steps:
        print(f"timed: {steps} steps fit in the {left:.0f} s left (fewer than --min-steps {args.min_steps}): "
              "not starting", file=sys.stderr)
        rc = EX_USAGE
    else:
        begun = time.time()
        rc = _wait(subprocess.Popen(train + ["--config", args.config, *rest, f"--total_steps={steps}"]),
                   deadline, args.grace)
        # SIGTERM can land in the exit after the export: a file written by this run is the whole schedule's
        plan["exported"] = bool(tc.export) and Path(tc.export).exists() and Path(tc.export).stat().st_mtime >= begun
        print(f"timed: train.py exited {rc} after {time.time() - begun:.0f} s", flush=True)
        if rc != 0 and plan["exported"]:
            print(f"timed: {tc.export} was written before that: the schedule is complete", flush=True)
            rc = 0
    plan.update(exit_status=rc, total_wall_s=round(time.time() - t0, 1))
    if args.out:
        _keep(args.out, tc, plan, ran=steps >= args.min_steps)
    return rc


def _keep(out, tc, plan, ran):
    """The run's artefacts into ``out``: when it ``ran``, metrics.jsonl and the export it
    wrote, else checkpoints.tar when it saved any; plan.json last."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    metrics = Path(tc.log_dir) / "metrics.jsonl"
    if ran and metrics.exists():
        _copy(metrics, out)
    if plan.get("exported"):
        _copy(tc.export, out)
    elif ran and Path(tc.ckpt_dir).is_dir() and any(Path(tc.ckpt_dir).iterdir()):
        _tar(tc.ckpt_dir, out)
    fileio.write_text(out / "plan.json", json.dumps(plan, indent=1) + "\n")


if __name__ == "__main__":
    sys.exit(main())
