"""Train PromptStereo: ``python train/train.py --config NAME [--field=value ...]``.

NAME is a file of ``train/configs/`` (``sceneflow``, ``unlimited``,
``tiny-synthetic``); any field of ``TrainConfig`` can be overridden, e.g.
``--total_steps=500 --crop=(64,128) --roots.sceneflow=/data/SceneFlow``.
Re-running the same command resumes from the latest checkpoint in ``ckpt_dir``.
Metrics go to stdout, ``<log_dir>/metrics.jsonl`` and TensorBoard event files in
``<log_dir>/tb``; the final weights are exported in the original torch layout.
"""

from __future__ import annotations

import sys
from pathlib import Path

if __package__ in (None, ""):
    # run as a script (python train/train.py): this folder would shadow the installed
    # `train` package with this very file
    _here = Path(__file__).resolve().parent
    sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _here]

import ast
import dataclasses
import importlib
import json
import math
import os
import time

import jax
import numpy as np

__all__ = ["load_config", "parse_args", "run", "main"]


def load_config(name):
    """Config file name ('tiny-synthetic' or 'tiny_synthetic') -> TrainConfig."""
    mod = importlib.import_module("train.configs." + name.replace("-", "_"))
    return mod.CONFIG


def _coerce(text, default):
    if text.lower() in ("none", "null"):
        return None
    if isinstance(default, bool):
        if text.lower() in ("1", "true", "yes", "on"):
            return True
        if text.lower() in ("0", "false", "no", "off"):
            return False
        raise ValueError(f"not a boolean: {text!r}")
    if isinstance(default, str):
        return text
    try:
        value = ast.literal_eval(text)
    except (ValueError, SyntaxError):
        return text
    if isinstance(default, float) and isinstance(value, int):
        value = float(value)
    if isinstance(value, list):
        value = tuple(value)
    return value


def parse_args(argv):
    """``['--config', 'x', '--a=1', '--roots.sceneflow=/p']`` -> TrainConfig."""
    name, overrides = None, []
    it = iter(argv)
    for arg in it:
        if arg == "--config":
            name = next(it, None)
        elif arg.startswith("--config="):
            name = arg.split("=", 1)[1]
        elif arg.startswith("--") and "=" in arg:
            overrides.append(arg[2:].split("=", 1))
        elif arg in ("-h", "--help"):
            print(__doc__)
            raise SystemExit(0)
        else:
            raise SystemExit(f"unexpected argument {arg!r}: use --config NAME and --field=value")
    if name is None:
        raise SystemExit("--config is required (sceneflow, unlimited or tiny-synthetic)")
    tc = load_config(name)
    fields = {f.name: f for f in dataclasses.fields(tc)}
    changes = {}
    for key, text in overrides:
        field, _, sub = key.partition(".")
        if field not in fields:
            raise SystemExit(f"unknown option --{field}; known: {', '.join(fields)}")
        if sub:  # a dict entry, e.g. roots.sceneflow
            d = dict(changes.get(field, getattr(tc, field)))
            d[sub] = text
            changes[field] = d
        else:
            changes[field] = _coerce(text, getattr(tc, field))
    tc = dataclasses.replace(tc, **changes)
    fmt = lambda v: v.format(name=tc.name) if isinstance(v, str) else v
    return dataclasses.replace(tc, ckpt_dir=fmt(tc.ckpt_dir), log_dir=fmt(tc.log_dir), export=fmt(tc.export))


def build_params(tc, mcfg):
    """Initial full parameters: DAv2 -> the original's initialisation; a PromptStereo
    checkpoint -> its weights; None -> PyTorch-default random init (seeded)."""
    from ps_jax import convert
    from ps_jax.model import init_params

    if tc.init is None:
        # jitted: the eager Linen init runs the whole forward op by op (minutes on a CPU)
        return jax.jit(lambda key: init_params(mcfg, key))(jax.random.PRNGKey(tc.seed))
    state = convert.read_state_dict(tc.init)
    if convert.is_dav2(state):
        return convert.init_from_dav2(state, mcfg, seed=tc.seed)
    return convert.params_from_state_dict(state, mcfg)


def build_loader(tc, step):
    from train.data.augment import Augmentor
    from train.data.loader import Loader

    if tc.data == "synthetic":
        from train.data.synthetic import SyntheticStereo

        h, w = tc.synth_size
        try:
            source = SyntheticStereo(h, w, max_disp=tc.synth_max_disp, length=tc.synth_length, seed=tc.seed,
                                     photos=tc.synth_photos, photo_prob=tc.synth_photo_prob)
        except (RuntimeError, OSError, ValueError) as e:  # photo textures missing or unreadable
            raise SystemExit(f"--synth_photos={tc.synth_photos}: {e}") from None
    else:
        from train.data.readers import FileDataset, build_mix

        source = FileDataset(build_mix(tc.data, tc.roots))
    return Loader(source, Augmentor(crop=tuple(tc.crop)), tc.batch, tc.seed, tc.workers, state={"step": step})


def validate(tc, params, mcfg):
    """EPE / Bad-x on the held-out synthetic pairs and every val set whose root exists.
    -> dict 'val/<name>/epe', 'val/<name>/bad<thr>', 'val/mean_epe'."""
    from ps_jax import datasets
    from ps_jax.api import Model
    from ps_jax.metrics import MetricAccumulator

    model = Model(params, mcfg.replace(dtype="float32", remat=False), name="val")
    out, epes = {}, []

    def score(name, samples, thr):
        acc = MetricAccumulator(thr, mcfg.max_disp)
        for i, (left, right, disp, valid) in enumerate(samples):
            acc.add(str(i), model.predict(left, right, tc.val_iters), disp, valid)
        s = acc.summary()
        if s.epe is not None:
            out[f"val/{name}/epe"], out[f"val/{name}/bad{thr:g}"] = s.epe, s.bad
            epes.append(s.epe)

    if tc.val_synthetic:
        from train.data.synthetic import SyntheticStereo

        ds = SyntheticStereo(*tc.crop, max_disp=tc.synth_max_disp, length=tc.val_synthetic, seed=tc.seed + 1,
                             photos=tc.synth_photos, photo_prob=tc.synth_photo_prob)
        score("synthetic", ((s["left"], s["right"], s["disp"], s["valid"]) for s in map(ds.__getitem__, range(len(ds)))), 2.0)
    for name, root in tc.val_sets:
        if not Path(root).is_dir():
            continue
        ds = datasets.build(name, root)
        score(name, ((s.left, s.right, s.disp, s.valid) for s in ds if s.disp is not None),
              datasets.get_config(name).threshold)
    if epes:
        out["val/mean_epe"] = float(np.mean(epes))
    return out


class Logger:
    """Metrics to stdout (one line per step), JSONL and TensorBoard event files."""

    def __init__(self, tc, total, start, enabled):
        self.enabled, self.total, self.start = enabled, total, start
        self.first, self.tb, self.jsonl = None, None, None
        if not enabled:
            return
        log_dir = Path(tc.log_dir)
        log_dir.mkdir(parents=True, exist_ok=True)
        self.jsonl = open(log_dir / "metrics.jsonl", "a", buffering=1)
        if tc.tensorboard:
            try:
                from tensorboardX import SummaryWriter

                self.tb = SummaryWriter(str(log_dir / "tb"))
            except ImportError:
                print("tensorboardX is not installed: no TensorBoard event files (pip install tensorboardX)",
                      file=sys.stderr)

    def log(self, step, metrics):
        """step = number of optimizer steps done; metrics = dict of floats."""
        if not self.enabled:
            return
        if "loss" in metrics and self.first is None:  # the first step includes the compile
            self.first = (step, time.time())
        done = step - self.first[0] if self.first else 0
        rate = done / max(time.time() - self.first[1], 1e-9) if done else 0.0
        eta = (self.total - step) / rate if rate > 0 else float("inf")
        rec = {"step": step, **{k: float(v) for k, v in metrics.items()}, "steps_per_s": rate}
        self.jsonl.write(json.dumps(rec) + "\n")
        if self.tb is not None:
            for k, v in metrics.items():
                self.tb.add_scalar(k if "/" in k else f"train/{k}", float(v), step)
        if "loss" in metrics:
            bar = "#" * int(20 * step / self.total)
            print(f"step {step}/{self.total} [{bar:<20}] loss {metrics['loss']:.4f} epe {metrics['epe']:.3f} "
                  f"1px {metrics['1px']:.3f} 3px {metrics['3px']:.3f} 5px {metrics['5px']:.3f} "
                  f"lr {metrics['lr']:.2e} | {rate:.2f} step/s ETA {_hms(eta)}", flush=True)
        else:
            print(f"step {step} " + " ".join(f"{k} {v:.4f}" for k, v in metrics.items()), flush=True)

    def close(self):
        if self.jsonl is not None:
            self.jsonl.close()
        if self.tb is not None:
            self.tb.close()


def _hms(s):
    if not math.isfinite(s):
        return "--:--"
    s = int(s)
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}" if s >= 3600 else f"{s // 60:02d}:{s % 60:02d}"


def run(tc):
    """Train (or resume) according to ``tc``; returns the final metrics dict."""
    from ps_jax.config import get_config
    from ps_jax.convert import save_torch
    from train import parallel
    from train.checkpoints import Checkpointer, StopFlag
    from train.step import StepConfig, init_state, make_step, merge

    parallel.maybe_initialize(tc.distributed)
    stop = StopFlag()
    mcfg = get_config(tc.preset).replace(dtype=tc.dtype, remat=tc.remat)
    sc = StepConfig(lr=tc.lr, total_steps=tc.total_steps, pct_start=tc.pct_start, weight_decay=tc.weight_decay,
                    clip=tc.clip, iters=tc.train_iters, stop_disp_grad=tc.stop_disp_grad, freeze=tuple(tc.freeze))
    state, const = init_state(build_params(tc, mcfg), mcfg, sc, tc.seed)
    mesh = parallel.make_mesh(tc.num_devices)
    step_fn, state_sh, const_sh = parallel.compile_step(make_step(mcfg, sc), mesh, state, const, tc.fsdp_min_size)
    ckpt = Checkpointer(tc.ckpt_dir, tc.keep, tc.best_metric if (tc.val_sets or tc.val_synthetic) else None)
    meta = {"config": json.loads(json.dumps(dataclasses.asdict(tc), default=str))}
    if ckpt.latest_step() is not None:
        state, const, saved = ckpt.restore(state, const, state_sh, const_sh)
        print(f"resumed from {tc.ckpt_dir} at step {int(state.step)}", flush=True)
    else:
        state, const = parallel.put(state, state_sh), parallel.put(const, const_sh)
    start = int(state.step)
    main_host = jax.process_index() == 0
    n_train = sum(int(np.prod(x.shape)) for x in jax.tree_util.tree_leaves(state.params))
    if main_host:
        print(f"{tc.name}: {tc.preset}, {n_train:,} trainable params, {jax.device_count()} devices, "
              f"batch {tc.batch} crop {tuple(tc.crop)}, iters {tc.train_iters}, steps {start}->{tc.total_steps}",
              flush=True)
    logger = Logger(tc, tc.total_steps, start, main_host)
    loader = build_loader(tc, start)
    metrics = {}
    step = start
    try:
        while step < tc.total_steps and not stop.stop:
            batch = parallel.shard_batch(next(loader), mesh)
            state, m = step_fn(state, const, batch)
            step += 1
            metrics = {k: float(v) for k, v in jax.device_get(m).items() if np.ndim(v) == 0}
            logger.log(step, metrics)
            val = None
            if (tc.val_sets or tc.val_synthetic) and (step % tc.val_every == 0 or step == tc.total_steps):
                val = validate(tc, _host(merge(state.params, const)), mcfg)
                logger.log(step, val)
            if step % tc.ckpt_every == 0 or step == tc.total_steps or stop.stop:
                ckpt.save(step, state, const, {**meta, "loader": loader.state(), "metrics": metrics}, val)
    finally:
        loader.close()
        ckpt.close()
        logger.close()
    if stop.stop:
        print(f"signal {stop.signal}: saved step {step}, exiting", flush=True)
        return metrics
    if tc.export and main_host:
        Path(tc.export).parent.mkdir(parents=True, exist_ok=True)
        save_torch(tc.export, _host(merge(state.params, const)))
        print(f"exported {tc.export}", flush=True)
    return metrics


def _host(tree):
    """Global arrays -> numpy on every host (gathers FSDP/multi-host shards)."""
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        return multihost_utils.process_allgather(tree, tiled=True)
    return jax.device_get(tree)


def main(argv=None):
    run(parse_args(sys.argv[1:] if argv is None else argv))
    return 0


if __name__ == "__main__":
    sys.exit(main())
