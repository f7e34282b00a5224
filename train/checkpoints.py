"""Training checkpoints (orbax) and a SIGTERM handler.

A checkpoint ``<dir>/<step>/`` holds the items ``state`` (step, trainable params,
optimizer state, RNG key data), ``const`` (the leaves held fixed: frozen and
gradless) and ``meta`` (JSON: loader position, config, metrics). orbax writes
into a temporary folder and renames it when complete, so the latest finished
checkpoint is never a broken one. Kept: the last ``keep`` plus the best by
``best_metric`` (when validation reports it).
"""

from __future__ import annotations

import os
import signal

import jax
import orbax.checkpoint as ocp
from orbax.checkpoint.checkpoint_managers import preservation_policy as pp

from train.step import TrainState

__all__ = ["Checkpointer", "StopFlag"]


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
                                            enable_async_checkpointing=async_save, create=True)
        # orbax's tensorstore writer wants an absolute path; configs give relative ones
        self.manager = ocp.CheckpointManager(os.path.abspath(directory), options=opts, item_names=("state", "const", "meta"))

    def latest_step(self):
        return self.manager.latest_step()

    def all_steps(self):
        return list(self.manager.all_steps())

    def save(self, step, state, const, meta, metrics=None):
        """Save at ``step``; ``metrics`` (dict of floats) ranks it for the 'best' slot."""
        if metrics is not None and self.best_metric and self.best_metric not in metrics:
            metrics = None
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

    def wait(self):
        self.manager.wait_until_finished()

    def close(self):
        self.manager.wait_until_finished()
        self.manager.close()


class StopFlag:
    """SIGTERM (and SIGINT) sets ``.stop``; the loop finishes its step, saves and exits 0."""

    def __init__(self, signals=(signal.SIGTERM, signal.SIGINT)):
        self.stop = False
        self.signal = None
        for s in signals:
            signal.signal(s, self._handle)

    def _handle(self, signum, frame):
        self.stop, self.signal = True, signum
