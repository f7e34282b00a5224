"""The paper's ablation rows, trained the same way and scored the same way.

``python -m train.ablate [--steps 300] [--rows convgru full ...]``

Each row is a config variant of one model (`ps_jax.config.ABLATIONS`) at the tiny
width, started from the same Depth Anything V2-style checkpoint (the ViT and mono head
of the package's default weights, frozen as in the original) and trained with the
tiny-synthetic recipe for the same number of steps on the built-in synthetic scenes, then scored on held-out synthetic pairs and
on the Middlebury Motorcycle pair (scikit-image's copy, every ground-truth pixel).
One JSON line per row goes to `--out`; a markdown table is printed at the end. A
row already in `--out` with the same budget is reused, so an interrupted run
continues where it stopped.

``python -m train.ablate --timing`` times each row's refinement instead (seconds per
iteration at the Motorcycle pair's padded size, random weights: the cost does not
depend on the values); run it on a quiet machine. Its lines go to `--timing-out` and
fill the table's time column.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np

ROWS = ("convgru", "pru-noprompt", "pru-motion", "pru-prompts", "full", "pru-random-init",
        "prompt-merged", "prompt-zero-init")


def _budget(a) -> dict:
    return dict(steps=a.steps, crop=list(a.crop), batch=a.batch, train_iters=a.train_iters,
                eval_iters=a.eval_iters, val_pairs=a.val_pairs, seed=a.seed, init="dav2-from-default")


def dav2_start(runs: Path) -> Path:
    """The shared starting point: the ViT and mono head of the first default weights
    (`train/init/`, the package's default weights where that file is absent) written as
    a Depth Anything V2 checkpoint, so that every variant starts as the
    original training does (DAv2 init; `pru_init` decides whether the PRU copies the
    mono head's refinement blocks) and no variant pays a compiled random init."""
    from safetensors.numpy import save_file
    from ps_jax import api, convert

    out = runs / "dav2_from_default.safetensors"
    if not out.is_file():
        from train.configs.tiny_real import CONFIG as TINY_REAL

        first = Path(__file__).resolve().parents[1] / TINY_REAL.init  # the first default weights
        state = convert.read_state_dict(first if first.is_file() else api._default_weights())
        dav2 = {("depth_head." + k[len("fnet.mono_head."):]) if k.startswith("fnet.mono_head.") else k[len("fnet."):]: v
                for k, v in state.items() if k.startswith(("fnet.pretrained.", "fnet.mono_head."))}
        runs.mkdir(parents=True, exist_ok=True)
        save_file(dav2, str(out), metadata={"format": "pt"})
    return out


def train_row(row: str, a) -> Path:
    from train.configs.tiny_synthetic import CONFIG
    from train.train import run

    start = dav2_start(Path(a.runs))
    runs = Path(a.runs) / row
    tc = dataclasses.replace(
        CONFIG, name=f"ablate-{row}", preset="tiny" if row == "full" else f"tiny-{row}", init=str(start),
        freeze=("fnet/pretrained", "fnet/mono_head"),
        total_steps=a.steps, crop=tuple(a.crop), batch=a.batch, train_iters=a.train_iters, seed=a.seed,
        val_every=a.steps, val_synthetic=0, ckpt_every=a.steps, keep=1, tensorboard=False,
        ckpt_dir=str(runs / "checkpoints"), log_dir=str(runs), export=str(runs / "final.safetensors"))
    if not Path(tc.export).is_file():
        run(tc)
    return Path(tc.export)


def score_row(row: str, weights: Path, a) -> dict:
    import jax
    import ps_jax
    from ps_jax.examples import load_motorcycle
    from ps_jax.metrics import MetricAccumulator, image_metrics, protocol_max_disp
    from train.data.synthetic import SyntheticStereo

    model = ps_jax.load_model(weights)
    assert model.config.variant() == ps_jax.get_config("tiny" if row == "full" else f"tiny-{row}").variant()
    ds = SyntheticStereo(*a.crop, max_disp=52.0, length=a.val_pairs, seed=a.seed + 1000, photos="skimage")
    scores = MetricAccumulator(2.0, protocol_max_disp(model.config.max_disp))
    for _ in ps_jax.evaluate(model, ds.samples(), iters=a.eval_iters, threshold=2.0, scores=scores):
        pass
    synthetic = scores.summary()
    left, right, gt = load_motorcycle()
    known = np.isfinite(gt)
    disp = model.predict(left, right, a.eval_iters)
    moto = image_metrics(disp, np.where(known, gt, 0.0), known, 2.0)
    times = {}
    for it in (4, 12):  # per-iteration cost: the slope between two iteration counts
        model.predict(left, right, it)
        t = time.perf_counter()
        model.predict(left, right, it)
        times[it] = time.perf_counter() - t
    n_params = sum(int(np.prod(x.shape)) for x in jax.tree_util.tree_leaves(model.params))
    n_unit = sum(int(np.prod(x.shape)) for x in jax.tree_util.tree_leaves(model.params["update_block"]))
    return dict(row=row, synthetic_epe=synthetic.epe, synthetic_bad2=synthetic.bad,
                motorcycle_epe=moto.epe, motorcycle_bad2=moto.bad, s_per_iter=(times[12] - times[4]) / 8,
                params=n_params, unit_params=n_unit)


def time_rows(rows, size=(512, 768), runs=3) -> list:
    """Seconds per refinement iteration of each row at `size`: the slope between 4 and 12
    iterations of the jitted forward, the median of `runs` timings each."""
    import jax
    import jax.numpy as jnp

    from ps_jax.bench import _time as bench_time
    from ps_jax.bench import random_params
    from ps_jax.config import get_config
    from ps_jax.model import forward

    h, w = size
    rng = np.random.default_rng(0)
    left = jnp.asarray(rng.uniform(0, 255, (1, h, w, 3)).astype(np.float32))
    right = jnp.roll(left, -8, axis=2)
    out = []
    for row in rows:
        cfg = get_config("tiny" if row == "full" else f"tiny-{row}")
        params = random_params(cfg)
        sec = {}
        for it in (4, 12):
            fn = jax.jit(lambda p, l, r, it=it: forward(p, cfg, l, r, it)["disp"]).lower(params, left, right).compile()
            sec[it] = bench_time(fn, (params, left, right), runs)
        r = dict(row=row, size=[h, w], s_per_iter=round((sec[12] - sec[4]) / 8, 4), s_4=round(sec[4], 4),
                 s_12=round(sec[12], 4))
        print(json.dumps(r), flush=True)
        out.append(r)
    return out


def table(results) -> str:
    lines = ["| variant | synthetic EPE (px) | synthetic Bad-2 (%) | Motorcycle EPE (px) | Motorcycle Bad-2 (%) "
             "| s / iteration (Motorcycle) | parameters (unit) |", "|---|---:|---:|---:|---:|---:|---:|"]
    for r in results:
        lines.append(f"| {r['row']} | {r['synthetic_epe']:.2f} | {r['synthetic_bad2']:.1f} | {r['motorcycle_epe']:.2f} "
                     f"| {r['motorcycle_bad2']:.1f} | {r['s_per_iter']:.3f} | {r['params']:,} ({r['unit_params']:,}) |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rows", nargs="+", default=list(ROWS), choices=ROWS, help="variants to train (default: all)")
    ap.add_argument("--steps", type=int, default=300, help="optimizer steps per variant")
    ap.add_argument("--crop", type=int, nargs=2, default=(64, 128), metavar=("H", "W"), help="training crop")
    ap.add_argument("--batch", type=int, default=4, help="pairs per step")
    ap.add_argument("--train-iters", type=int, default=8, help="refinement iterations while training")
    ap.add_argument("--eval-iters", type=int, default=16, help="refinement iterations when scoring")
    ap.add_argument("--val-pairs", type=int, default=16, help="held-out synthetic pairs")
    ap.add_argument("--seed", type=int, default=0, help="same seed for every variant")
    ap.add_argument("--runs", default="runs/ablate", help="checkpoints and exported weights per variant")
    ap.add_argument("--out", default="bench/ablation.jsonl", help="one JSON line per variant")
    ap.add_argument("--timing", action="store_true", help="only time each row's iterations (quiet machine)")
    ap.add_argument("--timing-out", default="bench/ablation_timing.jsonl", help="one JSON line per row timed")
    a = ap.parse_args(argv)
    timing = Path(a.timing_out)
    if a.timing:
        rows = time_rows(a.rows)
        timing.parent.mkdir(parents=True, exist_ok=True)
        timing.write_text("".join(json.dumps(r) + "\n" for r in rows))
        return 0
    out = Path(a.out)
    done = {}
    if out.is_file():
        for line in out.read_text().splitlines():
            r = json.loads(line)
            if r.get("budget") == _budget(a):
                done[r["row"]] = r
    for row in a.rows:
        if row in done:
            continue
        t = time.time()
        weights = train_row(row, a)
        r = dict(score_row(row, weights, a), budget=_budget(a), train_s=round(time.time() - t, 1))
        done[row] = r
        out.parent.mkdir(parents=True, exist_ok=True)
        with out.open("a") as f:
            f.write(json.dumps(r) + "\n")
        print(json.dumps(r), flush=True)
    if timing.is_file():  # quiet timings replace the ones taken beside training
        for line in timing.read_text().splitlines():
            t = json.loads(line)
            if t["row"] in done:
                done[t["row"]] = dict(done[t["row"]], s_per_iter=t["s_per_iter"])
    print(table([done[r] for r in a.rows if r in done]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
