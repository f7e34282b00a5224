"""Training-state checkpoints (orbax: params, optimizer, loader position) and a
SIGTERM handler; model weight files are `ps_jax/convert.py`.

A checkpoint ``<dir>/<step>/`` holds the items ``state`` (step, trainable params,
optimizer state, RNG key data), ``const`` (the leaves held fixed: frozen and
gradless) and ``meta`` (JSON: loader position, config, metrics). orbax writes
into a temporary folder and renames it when complete (leftover temporary folders
of a killed run are removed when the next run opens the folder). A state holding
a NaN/inf is never saved. Resume takes the newest checkpoint that reads back whole
and finite; newer ones that do not (truncated files, missing or garbled metadata)
are moved aside to ``<step>.corrupt``. Kept: the last ``keep`` plus the best by
``best_metric`` (when validation reports it).
"""

from __future__ import annotations

import os
import signal
import sys
import threading

import jax
import orbax.checkpoint as ocp
from orbax.checkpoint.checkpoint_managers import preservation_policy as pp

from train.step import TrainState, nonfinite_leaves

__all__ = ["Checkpointer", "StopFlag", "NonFiniteState", "NoReadableCheckpoint", "EX_PREEMPTED"]

EX_PREEMPTED = 75  # EX_TEMPFAIL: stopped by SIGTERM/SIGINT, resumable; schedulers requeue on it


class NonFiniteState(ValueError):
    """A state holding NaN/inf was about to be saved (the message names the tensors)."""


class NoReadableCheckpoint(RuntimeError):
    """Checkpoints exist but none of them reads back whole."""


def _first_line(e):
    text = str(e).strip().splitlines()
    return f"{type(e).__name__}: {text[0][:200] if text else ''}"


def _as_dict(state: TrainState):
    return {"step": state.step, "params": state.params, "opt_state": state.opt_state, "rng": state.rng}


def _abstract(tree, shardings=None):
    if shardings is None:
        return jax.tree_util.tree_map(ocp.utils.to_shape_dtype_struct, tree)
    return jax.tree_util.tree_map(lambda x, s: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=s), tree, shardings)


class Checkpointer:
    """Thin wrapper of ``ocp.CheckpointManager`` for this training loop.

    best_metric: key of the ``metrics`` dict passed to :meth:`save` (e.g.
    ``'val/epe'``); best_mode 'min' or 'max'.
    """

    def __init__(self, directory, keep=3, best_metric=None, best_mode="min", async_save=True):
        self.best_metric = best_metric
        policies = [pp.LatestN(n=int(keep))]
        if best_metric:
            sign = -1.0 if best_mode == "min" else 1.0
            # BestN keeps the n largest: negate for 'min'
            policies.append(pp.BestN(get_metric_fn=lambda m: sign * float(m[best_metric]), n=1,
                                     keep_checkpoints_without_metrics=False))
        opts = ocp.CheckpointManagerOptions(preservation_policy=pp.AnyPreservationPolicy(policies),
                                            enable_async_checkpointing=async_save, create=True,
                                            cleanup_tmp_directories=True)
        # orbax's tensorstore writer wants an absolute path; configs give relative ones
        self.directory = os.path.abspath(directory)
        self.manager = ocp.CheckpointManager(self.directory, options=opts, item_names=("state", "const", "meta"))

    def latest_step(self):
        return self.manager.latest_step()

    def all_steps(self):
        return list(self.manager.all_steps())

    def save(self, step, state, const, meta, metrics=None):
        """Save at ``step``; ``metrics`` (dict of floats) ranks it for the 'best' slot."""
        if metrics is not None and self.best_metric and self.best_metric not in metrics:
            metrics = None
        bad = nonfinite_leaves({"params": state.params, "opt_state": state.opt_state, "const": const})
        if bad:
            raise NonFiniteState(f"not saving step {int(step)}: non-finite values in {len(bad)} tensors "
                                 f"({', '.join(bad[:5])}{', ...' if len(bad) > 5 else ''})")
        args = ocp.args.Composite(state=ocp.args.StandardSave(_as_dict(state)),
                                  const=ocp.args.StandardSave(const), meta=ocp.args.JsonSave(meta))
        return self.manager.save(int(step), args=args, metrics=metrics, force=True)

    def restore(self, state, const, state_shardings=None, const_shardings=None, step=None):
        """Restore ``step`` (default latest) into the structure (and shardings) of
        ``state``/``const``. Returns (TrainState, const, meta)."""
        step = self.latest_step() if step is None else step
        args = ocp.args.Composite(
            state=ocp.args.StandardRestore(_abstract(_as_dict(state), None if state_shardings is None
                                                     else _as_dict(state_shardings))),
            const=ocp.args.StandardRestore(_abstract(const, const_shardings)),
            meta=ocp.args.JsonRestore())
        r = self.manager.restore(step, args=args)
        s = r["state"]
        return TrainState(s["step"], s["params"], s["opt_state"], s["rng"]), r["const"], r["meta"]

    def latest_meta(self):
        """(step, meta) of the newest checkpoint whose ``meta`` item reads back; None if none."""
        for step in sorted(self.all_steps(), reverse=True):
            try:
                return step, self.manager.restore(step, args=ocp.args.Composite(meta=ocp.args.JsonRestore()))["meta"]
            except Exception:  # a damaged step: restore_latest reports it
                continue
        return None

    def restore_latest(self, state, const, state_shardings=None, const_shardings=None, log=print):
        """Restore the newest checkpoint that reads back whole and finite; returns
        (TrainState, const, meta, step) or None when the folder holds no checkpoint.

        Each newer unreadable one is reported in one line through ``log`` and moved
        to ``<step>.corrupt`` beside it (kept for inspection, out of orbax's way).
        Raises NoReadableCheckpoint when checkpoints exist and none reads back.
        """
        steps = sorted(self.all_steps(), reverse=True)
        if not steps:
            return None
        bad = []
        for step in steps:
            try:
                st, c, meta = self.restore(state, const, state_shardings, const_shardings, step)
                nonfinite = nonfinite_leaves({"params": st.params, "opt_state": st.opt_state, "const": c})
                if nonfinite:
                    raise NonFiniteState(f"non-finite values in {', '.join(nonfinite[:3])}")
            except Exception as e:  # orbax/tensorstore/json raise many types for a damaged folder
                bad.append((step, _first_line(e)))
                continue
            for b, why in bad:
                aside = self._set_aside(b)
                log(f"checkpoint {b} in {self.directory} is unreadable ({why}); moved to {aside}, "
                    f"resuming from step {step}")
            if bad:
                self.manager.reload()
            return st, c, meta, step
        raise NoReadableCheckpoint(f"no readable checkpoint in {self.directory}: " +
                                   "; ".join(f"step {b}: {why}" for b, why in bad))

    def _set_aside(self, step):
        src = os.path.join(self.directory, str(step))
        dst, n = src + ".corrupt", 1
        while os.path.exists(dst):
            n += 1
            dst = f"{src}.corrupt{n}"
        os.rename(src, dst)
        return dst

    def wait(self):
        self.manager.wait_until_finished()

    def close(self):
        self.manager.wait_until_finished()
        self.manager.close()


class StopFlag:
    """SIGTERM (and SIGINT) handling of the training loop.

    With a step done since the last save, a signal sets ``.stop``: the loop finishes
    that step, saves and exits ``EX_PREEMPTED``. With none (before the first step,
    e.g. during the first compile, or right after a save) there is nothing to save:
    a watcher thread woken by the signal's wakeup fd waits for a pending save and
    exits ``EX_PREEMPTED`` at once, without waiting for the compile to return (the
    main thread's Python handler would only run after it).

    The loop reports progress with :meth:`stepped` and :meth:`saved`; ``on_exit``
    (called by the watcher before exiting) waits for pending checkpoint writes.
    """

    def __init__(self, signals=(signal.SIGTERM, signal.SIGINT), on_exit=None):
        self.stop = False
        self.signal = None
        self.on_exit = on_exit
        self._step = self._saved = None
        self._lock = threading.Lock()
        for s in signals:
            signal.signal(s, self._handle)
        self._rfd, wfd = os.pipe()
        os.set_blocking(wfd, False)
        self._old_wakeup = signal.set_wakeup_fd(wfd, warn_on_full_buffer=False)
        threading.Thread(target=self._watch, daemon=True, name="stopflag").start()

    def stepped(self, step):
        with self._lock:
            self._step = step

    def saved(self, step):
        with self._lock:
            self._saved = step

    def _handle(self, signum, frame):
        self.stop, self.signal = True, signum

    def _watch(self):
        while True:
            data = os.read(self._rfd, 1)
            if not data:
                return
            with self._lock:
                idle = self._step == self._saved
                if idle:
                    if self.on_exit is not None:
                        self.on_exit()
                    what = "before the first step" if self._step is None else f"no step since step {self._step}"
                    print(f"signal {data[0]}: {what}, nothing to save, exiting ({EX_PREEMPTED})",
                          file=sys.stdout, flush=True)
                    os._exit(EX_PREEMPTED)
            self.stop, self.signal = True, data[0]
