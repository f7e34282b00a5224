"""Train PromptStereo: ``python train/train.py --config NAME [--field value ...]``.

NAME is a file of ``train/configs/`` (``sceneflow``, ``unlimited``,
``tiny-synthetic``); any field of ``TrainConfig`` can be overridden (``--help``
lists them), e.g. ``--total_steps=500 --crop 64 128 --roots.sceneflow /data/SceneFlow``.
Re-running the same command resumes from the latest readable checkpoint in
``ckpt_dir``; a changed field that changes the run is refused unless
``--allow_config_change True``. Metrics go to stdout, ``<log_dir>/metrics.jsonl``
and TensorBoard event files in ``<log_dir>/tb``; the final weights are exported
in the original torch layout.

Exit status: 0 done; 2 bad command line or config (one line); 3 stopped after
``max_nonfinite_steps`` non-finite steps in a row (nothing saved after the last
good step); 75 (EX_TEMPFAIL) stopped by SIGTERM/SIGINT, resumable.
"""

from __future__ import annotations

import sys
from pathlib import Path

if __package__ in (None, ""):
    # run as a script (python train/train.py): this folder would shadow the installed
    # `train` package with this very file
    _here = Path(__file__).resolve().parent
    sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _here]

import dataclasses
import importlib
import json
import math
import os
import pkgutil
import time
import typing

import jax
import numpy as np

from ps_jax.progress import bar_text

__all__ = ["load_config", "known_configs", "parse_args", "config_changes", "run", "main",
           "EX_USAGE", "EX_DIVERGED"]

EX_USAGE = 2  # bad command line, unknown config, refused resume
EX_DIVERGED = 3  # max_nonfinite_steps non-finite steps in a row

# fields that do not change what the run computes (where it writes, how often, how fast)
RUN_NEUTRAL = frozenset({"name", "stop_step", "ckpt_dir", "ckpt_every", "keep", "log_dir", "tensorboard", "export",
                         "workers", "distributed", "num_devices", "fsdp_min_size", "val_every", "val_sets",
                         "val_synthetic", "val_iters", "best_metric", "max_nonfinite_steps", "allow_config_change"})


class RunError(Exception):
    """The run stops with ``code`` and a one-line ``message``."""

    def __init__(self, code, message):
        super().__init__(message)
        self.code = code


def known_configs():
    """Names of the config files in train/configs/ (dashes, as on the command line)."""
    import train.configs

    return sorted(m.name.replace("_", "-") for m in pkgutil.iter_modules(train.configs.__path__) if m.name != "base")


def load_config(name):
    """Config file name ('tiny-synthetic' or 'tiny_synthetic') -> TrainConfig."""
    if name.replace("_", "-") not in known_configs():
        raise RunError(EX_USAGE, f"unknown config {name!r}; known: {', '.join(known_configs())}")
    mod = importlib.import_module("train.configs." + name.replace("-", "_"))
    return mod.CONFIG


def _optional_str_fields(cls):
    hints = typing.get_type_hints(cls)
    return [f.name for f in dataclasses.fields(cls)
            if type(None) in typing.get_args(hints[f.name]) and str in typing.get_args(hints[f.name])]


_BOOL_WORDS = {"true": "True", "yes": "True", "on": "True", "1": "True",
               "false": "False", "no": "False", "off": "False", "0": "False"}


def _bools_any_case(argv, cls):
    """tyro takes booleans as True/False only; accept true/false/yes/no/on/off/1/0 too."""
    hints = typing.get_type_hints(cls)
    flags = {f"--{f.name}" for f in dataclasses.fields(cls) if hints[f.name] is bool}
    out, argv = [], list(argv)
    for i, a in enumerate(argv):
        name, eq, value = a.partition("=")
        if eq and name in flags:
            a = f"{name}={_BOOL_WORDS.get(value.lower(), value)}"
        elif i > 0 and argv[i - 1] in flags:
            a = _BOOL_WORDS.get(a.lower(), a)
        out.append(a)
    return out


def parse_args(argv):
    """``['--config', 'x', '--total_steps=1', '--crop', '64', '128']`` -> TrainConfig.

    ``--config`` picks the defaults; tyro parses every TrainConfig field over them
    (``--help`` with a config lists the fields and their values).
    """
    import argparse

    import tyro

    pre = argparse.ArgumentParser(add_help=False, allow_abbrev=False)
    pre.add_argument("--config")
    known, rest = pre.parse_known_args(argv)
    if known.config is None:
        if any(a in ("-h", "--help") for a in rest):
            print(__doc__)
            raise SystemExit(0)
        raise RunError(EX_USAGE, f"--config is required ({', '.join(known_configs())})")
    base = load_config(known.config)
    tc = tyro.cli(type(base), default=base, args=_bools_any_case(rest, type(base)), prog=f"train.py --config {known.config}",
                  description=__doc__.split("\n\n")[0], use_underscores=True,
                  config=(tyro.conf.FlagConversionOff,))
    # 'none' (any case) means None for the optional paths, as in --export=none
    nones = {f: None for f in _optional_str_fields(type(tc))
             if isinstance(getattr(tc, f), str) and getattr(tc, f).lower() in ("none", "null")}
    tc = dataclasses.replace(tc, **nones)
    fmt = lambda v: v.format(name=tc.name) if isinstance(v, str) else v
    return dataclasses.replace(tc, ckpt_dir=fmt(tc.ckpt_dir), log_dir=fmt(tc.log_dir), export=fmt(tc.export))


def _jsonable(tc):
    return json.loads(json.dumps(dataclasses.asdict(tc), default=str))


def config_changes(saved, now):
    """Saved and current config dicts (JSON form) -> ['field: old -> new', ...] over the
    fields that change the run (not RUN_NEUTRAL); fields missing on one side count, except
    a field newer than the checkpoint left at its default (defaults keep the old behaviour)."""
    from train.configs.base import TrainConfig

    defaults = _jsonable(TrainConfig())
    out = []
    for k in sorted(set(saved) | set(now)):
        if k in RUN_NEUTRAL:
            continue
        old, new = saved.get(k, "<absent>"), now.get(k, "<absent>")
        if k not in saved and k in defaults and new == defaults[k]:
            continue
        if old != new:
            out.append(f"{k}: {json.dumps(old)} -> {json.dumps(new)}")
    return out


def build_params(tc, mcfg):
    """Initial full parameters: DAv2 -> the original's initialisation; a PromptStereo
    checkpoint -> its weights; None -> PyTorch-default random init (seeded)."""
    from ps_jax import convert
    from ps_jax.model import init_params

    if tc.init is None:
        if tc.widen:
            raise RunError(EX_USAGE, "--widen grows the --init checkpoint, and there is none")
        return init_params(mcfg, tc.seed)  # drawn on the host: seconds, nothing compiled
    if tc.widen and tc.init_variant:
        raise RunError(EX_USAGE, "--init_variant and --widen are two ways to read --init; pick one")
    if tc.widen:  # a narrower model of its own stored config, grown into mcfg's widths
        from train.widen import widen

        params, cfg, _ = convert.load_params(tc.init, max_disp=mcfg.max_disp, seed=tc.seed)
        try:
            return widen(params, cfg, mcfg, seed=tc.seed)
        except ValueError as e:
            raise RunError(EX_USAGE, f"--widen: {tc.init} -> {tc.preset}: {e}") from None
    if tc.init_variant:  # its own stored config, then the tensors mcfg's variant also has
        from train.variant import AnotherWidth, start_from

        try:  # a checkpoint that does not load fails as every --init does; another width is a usage error
            params, report, _, _ = start_from(tc.init, mcfg, tc.seed)
        except AnotherWidth as e:
            raise RunError(EX_USAGE, f"--init_variant: {tc.init} -> {tc.preset}: {e}") from None
        for what, keys in report.items():
            if keys:
                print(f"init_variant: {what} {len(keys)} tensors: {', '.join(keys)}", flush=True)
        return params
    params, cfg, _ = convert.load_params(tc.init, preset=mcfg, max_disp=mcfg.max_disp, seed=tc.seed)
    convert.check_same_weights(cfg, mcfg, tc.init)
    return params


MONO_DEPTH_CONV = "fnet/mono_head/scratch/output_conv2_2"  # the mono head's last conv, before its final ReLU


def set_mono_bias(params, bias):
    """params with the mono head's last bias (its depth's pre-ReLU offset) set to `bias`.
    A head whose final ReLU is dead (depth 0 everywhere: the tiny preset's random init
    does this) gives the structure cue and the fusion nothing and gets no gradient; a
    positive offset revives it without changing what its weights compute otherwise."""
    from ps_jax.tree import flatten, unflatten

    flat = flatten(params)
    key = tuple(f"{MONO_DEPTH_CONV}/bias".split("/"))
    if key not in flat:
        raise RunError(EX_USAGE, f"--mono_bias: the model has no {MONO_DEPTH_CONV}/bias")
    flat[key] = np.full(np.shape(flat[key]), bias, np.asarray(flat[key]).dtype)
    return unflatten(flat)


def build_loader(tc, step):
    from train.data.augment import Augmentor
    from train.data.loader import Loader

    if tc.data == "synthetic":
        from train.data.synthetic import SyntheticStereo

        h, w = tc.synth_size
        try:
            source = SyntheticStereo(h, w, max_disp=tc.synth_max_disp, length=tc.synth_length, seed=tc.seed,
                                     photos=tc.synth_photos, photo_prob=tc.synth_photo_prob, style=tc.synth_style,
                                     dense=tc.synth_dense)
        except (RuntimeError, OSError, ValueError) as e:  # photo textures missing or unreadable
            raise SystemExit(f"--synth_photos={tc.synth_photos}: {e}") from None
    else:
        from train.data.readers import FileDataset, build_mix

        source = FileDataset(build_mix(tc.data, tc.roots))
    lo, hi = tc.aug_scale
    aug = Augmentor(crop=tuple(tc.crop), min_scale=float(lo), max_scale=float(hi))
    return Loader(source, aug, tc.batch, tc.seed, tc.workers, state={"step": step})


def validate(tc, params, mcfg):
    """EPE / Bad-x on the held-out synthetic pairs and every val set whose root exists,
    scored by ``ps_jax.evaluate`` as ``ps-jax eval`` scores (the protocol's mask limit:
    192, or the model's range where larger).
    -> dict 'val/<name>/epe', 'val/<name>/bad<thr>', 'val/mean_epe'."""
    from ps_jax import protocol
    from ps_jax.api import Model
    from ps_jax.evaluation import evaluate
    from ps_jax.metrics import MetricAccumulator, protocol_max_disp

    # at val_input_scale the pair is resized first; max_disp stays the network's own range
    model = Model(params, mcfg.replace(dtype="float32", remat=False), name="val", input_scale=tc.val_input_scale)
    max_disp = protocol_max_disp(mcfg.max_disp)
    out, epes = {}, []

    def score(name, dataset, thr):
        acc = MetricAccumulator(thr, max_disp)
        for _ in evaluate(model, dataset, iters=tc.val_iters, threshold=thr, max_disp=max_disp, scores=acc):
            pass
        s = acc.summary()
        if s.epe is not None:
            out[f"val/{name}/epe"], out[f"val/{name}/bad{thr:g}"] = s.epe, s.bad
            epes.append(s.epe)

    if tc.val_synthetic:
        from train.data.synthetic import SyntheticStereo

        ds = SyntheticStereo(*tc.crop, max_disp=tc.synth_max_disp, length=tc.val_synthetic, seed=tc.seed + 1,
                             photos=tc.synth_photos, photo_prob=tc.synth_photo_prob, style=tc.synth_style,
                             dense=tc.synth_dense)
        score("synthetic", ds.samples(), 2.0)
    for name, root in tc.val_sets:
        if Path(root).is_dir():
            score(name, protocol.build(name, root), protocol.eval_config(name).threshold)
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
            bar = bar_text(step / self.total, 20, empty=" ")
            print(f"step {step}/{self.total} {bar} loss {metrics['loss']:.4f} epe {metrics['epe']:.3f} "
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


def check_mono_loss(tc):
    """A mono loss the mono head cannot learn from is a usage error, not a silent no-op."""
    from train.step import _matches

    if not (math.isfinite(tc.mono_loss) and tc.mono_loss >= 0):
        raise RunError(EX_USAGE, f"--mono_loss must be a finite weight >= 0, got {tc.mono_loss}")
    if tc.mono_bias is not None and not math.isfinite(tc.mono_bias):
        raise RunError(EX_USAGE, f"--mono_bias must be finite, got {tc.mono_bias}")
    if tc.mono_loss and tc.detach_backbone:
        raise RunError(EX_USAGE, "--mono_loss needs --detach_backbone False: the detached mono head gets no gradient")
    if tc.mono_loss and _matches(f"{MONO_DEPTH_CONV}/kernel", tc.freeze):
        raise RunError(EX_USAGE, "--mono_loss needs the mono head trained, but --freeze holds fnet/mono_head")


def check_edge_loss(tc):
    """The jump band's weight must be a finite weight >= 0 and its radius a whole px >= 1."""
    if not (math.isfinite(tc.edge_loss) and tc.edge_loss >= 0):
        raise RunError(EX_USAGE, f"--edge_loss must be a finite weight >= 0, got {tc.edge_loss}")
    if tc.edge_loss and not (isinstance(tc.edge_radius, int) and tc.edge_radius >= 1):
        raise RunError(EX_USAGE, f"--edge_radius must be a whole number of px >= 1, got {tc.edge_radius}")


def check_mono_live(tc, step, metrics):
    """A mono loss on a head whose depth is 0 on every pixel (its final ReLU dead) trains
    nothing: stop at the first step, before anything is saved, and name the remedy."""
    if tc.mono_loss and metrics.get("mono_live", 1.0) == 0.0:
        raise RunError(EX_USAGE, f"step {step}: the mono head's depth is 0 on every pixel (its final ReLU is dead), "
                                 "so --mono_loss has no gradient to give it; pass --mono_bias 1 to revive it "
                                 "(nothing saved)")


def run(tc):
    """Train (or resume) according to ``tc``; returns the final metrics dict.

    Raises RunError (code EX_USAGE, EX_DIVERGED or EX_PREEMPTED, one-line message)
    where the run does not finish.
    """
    from ps_jax.config import get_config
    from ps_jax.convert import save_torch
    from train import parallel
    from train.checkpoints import EX_PREEMPTED, Checkpointer, NoReadableCheckpoint, NonFiniteState, StopFlag
    from train.step import StepConfig, init_state, make_step, merge, nonfinite_leaves

    check_mono_loss(tc)
    check_edge_loss(tc)
    parallel.maybe_initialize(tc.distributed)
    ckpt = Checkpointer(tc.ckpt_dir, tc.keep, tc.best_metric if (tc.val_sets or tc.val_synthetic) else None)
    stop = StopFlag(on_exit=ckpt.wait)
    meta = {"config": _jsonable(tc)}
    found = ckpt.latest_meta()
    if found is not None:  # before any compute: a changed run is refused, not resumed
        changes = config_changes(found[1].get("config", {}), meta["config"])
        if changes and not tc.allow_config_change:
            ckpt.close()
            raise RunError(EX_USAGE, f"{tc.ckpt_dir} holds step {found[0]} of another run: "
                                     + "; ".join(changes) + " (pass --allow_config_change True to resume anyway)")
        if changes:
            print(f"resuming with a changed config: {'; '.join(changes)}", flush=True)
    mcfg = get_config(tc.preset).replace(dtype=tc.dtype, remat=tc.remat, detach_backbone=tc.detach_backbone)
    if tc.max_disp is not None:
        mcfg = mcfg.replace(max_disp=int(tc.max_disp))
    sc = StepConfig(lr=tc.lr, total_steps=tc.total_steps, pct_start=tc.pct_start, weight_decay=tc.weight_decay,
                    clip=tc.clip, iters=tc.train_iters, stop_disp_grad=tc.stop_disp_grad, freeze=tuple(tc.freeze),
                    mono_loss=tc.mono_loss, edge_loss=tc.edge_loss, edge_radius=tc.edge_radius)
    params = build_params(tc, mcfg)
    if tc.mono_bias is not None:
        params = set_mono_bias(params, tc.mono_bias)
    state, const = init_state(params, mcfg, sc, tc.seed)
    mesh = parallel.make_mesh(tc.num_devices)
    step_fn, state_sh, const_sh = parallel.compile_step(make_step(mcfg, sc), mesh, state, const, tc.fsdp_min_size)
    try:
        restored = ckpt.restore_latest(state, const, state_sh, const_sh, log=lambda m: print(m, flush=True))
    except NoReadableCheckpoint as e:
        ckpt.close()
        raise RunError(EX_USAGE, f"{e} (move the folder away or pass another --ckpt_dir)") from None
    if restored is not None:
        state, const, _, at = restored
        print(f"resumed from {tc.ckpt_dir} at step {int(state.step)}", flush=True)
        stop.stepped(at)
        stop.saved(at)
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
    step = saved = start
    end = tc.total_steps if tc.stop_step is None else min(int(tc.stop_step), tc.total_steps)
    in_a_row = skipped = 0
    try:
        while step < end and not stop.stop:
            batch = parallel.shard_batch(next(loader), mesh)
            state, m = step_fn(state, const, batch)
            step += 1
            stop.stepped(step)
            metrics = {k: float(v) for k, v in jax.device_get(m).items() if np.ndim(v) == 0}
            logger.log(step, metrics)
            if step == start + 1:
                check_mono_live(tc, step, metrics)
            if metrics["finite"] < 0.5:  # the step kept the previous params and optimizer state
                in_a_row, skipped = in_a_row + 1, skipped + 1
                print(f"step {step}: non-finite loss {metrics['loss']} / grad norm {metrics['grad_norm']}: "
                      f"update skipped ({in_a_row} in a row, {skipped} in this run)", file=sys.stderr, flush=True)
                if in_a_row >= tc.max_nonfinite_steps:
                    raise RunError(EX_DIVERGED, f"stopping at step {step}: {in_a_row} non-finite steps in a row "
                                                f"(max_nonfinite_steps={tc.max_nonfinite_steps}); nothing saved after "
                                                f"step {saved}, the last checkpoint in {tc.ckpt_dir}")
            else:
                in_a_row = 0
            val = None
            if (tc.val_sets or tc.val_synthetic) and (step % tc.val_every == 0 or step == tc.total_steps):
                val = validate(tc, _host(merge(state.params, const)), mcfg)
                logger.log(step, val)
            if step % tc.ckpt_every == 0 or step == end or stop.stop:
                try:
                    ckpt.save(step, state, const, {**meta, "loader": loader.state(), "metrics": metrics}, val)
                except NonFiniteState as e:
                    raise RunError(EX_DIVERGED, str(e)) from None
                saved = step
                stop.saved(step)
    finally:
        loader.close()
        ckpt.close()
        logger.close()
    if stop.stop:
        what = f"saved step {step}" if saved == step and step > start else f"nothing to save since step {saved}"
        raise RunError(EX_PREEMPTED, f"signal {stop.signal}: {what}, exiting ({EX_PREEMPTED})")
    if step < tc.total_steps:
        print(f"stopped at step {step} (stop_step {tc.stop_step}; the schedule runs to {tc.total_steps}): "
              f"{'saved' if saved == step else 'nothing new to save'}; run again without stop_step to go on",
              flush=True)
        return metrics
    if tc.export and main_host:
        final = _host(merge(state.params, const))
        bad = nonfinite_leaves(final)
        if bad:
            raise RunError(EX_DIVERGED, f"not exporting {tc.export}: non-finite values in {', '.join(bad[:5])}")
        Path(tc.export).parent.mkdir(parents=True, exist_ok=True)
        # the stored config is the inference one: detach_backbone only routes training gradients
        save_torch(tc.export, final, cfg=mcfg.replace(detach_backbone=True))
        print(f"exported {tc.export}", flush=True)
    return metrics


def _host(tree):
    """Global arrays -> numpy on every host (gathers FSDP/multi-host shards)."""
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        return multihost_utils.process_allgather(tree, tiled=True)
    return jax.device_get(tree)


def main(argv=None):
    """Command line entry; returns the exit status (see the module docstring)."""
    try:
        run(parse_args(sys.argv[1:] if argv is None else argv))
    except RunError as e:
        stream = sys.stdout if e.code == 75 else sys.stderr
        print(f"train.py: {e}" if e.code != 75 else str(e), file=stream, flush=True)
        return e.code
    return 0


if __name__ == "__main__":
    sys.exit(main())
