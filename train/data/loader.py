"""Deterministic, resumable, host-sharded batch loader on top of grain.

Global step ``t`` covers positions ``t*B .. t*B+B-1`` of an endless stream of
epochs (``B`` = global batch). Epoch ``e`` is a permutation of the dataset
drawn from ``default_rng([seed, 0, e])``, with the incomplete last batch
dropped. The sample in slot ``j`` of step ``t`` is augmented with
``default_rng([seed, 1, t, j])``. Host ``h`` of ``n`` builds slots
``h*B/n .. (h+1)*B/n - 1``. Everything is a pure function of (seed, step),
so the loader state is just the next step number, and resuming from it
reproduces the same batches whatever the worker count.

A sample that fails to decode (the source raises :class:`ps_jax.datasets.DatasetError`) is reported
on stderr with its step, slot and file, and replaced by the next index that
decodes (at most ``MAX_BAD`` tries): a pure function of the index too, so every
resume skips it the same way instead of stopping at the same step.

grain's ``MapDataset`` over step numbers + ``mp_prefetch`` runs whole
batches in worker processes; shared memory carries the arrays back.
"""

from __future__ import annotations

import sys

import numpy as np

from ps_jax.datasets import DatasetError

__all__ = ["BatchBuilder", "Loader", "MAX_BAD"]

_KEYS = ("left", "right", "disp", "valid")
MAX_BAD = 16  # this many undecodable samples in a row: the dataset itself is broken


def _worker_init(worker_index, worker_count):
    """One OpenCV thread per worker process: the processes already fill the cores."""
    import cv2

    cv2.setNumThreads(1)


class BatchBuilder:
    """Picklable ``step -> host batch`` function (runs inside grain workers).

    Returns dict of left/right float32 [b, H, W, 3] (0..255), disp/valid float32
    [b, H, W], plus ``index`` int64 [b] (dataset index of each sample).
    """

    def __init__(self, source, transform, global_batch, seed, process_index, process_count, shuffle=True):
        if global_batch % process_count:
            raise ValueError(f"global batch {global_batch} does not split over {process_count} hosts")
        if len(source) < global_batch:
            raise ValueError(f"dataset of {len(source)} samples is smaller than one batch ({global_batch})")
        self.source, self.transform = source, transform
        self.global_batch, self.seed, self.shuffle = int(global_batch), int(seed), bool(shuffle)
        self.local = self.global_batch // process_count
        self.first_slot = process_index * self.local
        self.steps_per_epoch = len(source) // self.global_batch
        self._perm = (None, None)

    def _order(self, epoch):
        if self._perm[0] != epoch:
            n = len(self.source)
            perm = np.random.default_rng([self.seed, 0, epoch]).permutation(n) if self.shuffle else np.arange(n)
            self._perm = (epoch, perm)  # one epoch cached: consecutive steps share it
        return self._perm[1]

    def indices(self, step):
        """Dataset indices of this host's slots at ``step``; int64 [b]."""
        epoch, k = divmod(int(step), self.steps_per_epoch)
        start = k * self.global_batch + self.first_slot
        return self._order(epoch)[start:start + self.local]

    def _read(self, index, step, slot):
        """-> (sample, index used): ``index``, or the next one that decodes."""
        n = len(self.source)
        for k in range(min(MAX_BAD, n)):
            i = (int(index) + k) % n
            try:
                return self.source[i], i
            except DatasetError as e:
                print(f"step {step} slot {slot}: skipped sample {i}: {e}", file=sys.stderr, flush=True)
        raise RuntimeError(f"step {step}: {min(MAX_BAD, n)} samples in a row from index {int(index)} "
                           "fail to decode (see the lines above)")

    def __call__(self, step):
        samples, used = [], []
        for j, idx in enumerate(self.indices(step)):
            sample, i = self._read(idx, int(step), self.first_slot + j)
            if self.transform is not None:
                rng = np.random.default_rng([self.seed, 1, int(step), self.first_slot + j])
                sample = self.transform(sample, rng)
            samples.append(sample)
            used.append(i)
        batch = {k: np.stack([np.asarray(s[k], np.float32) for s in samples]) for k in _KEYS}
        batch["index"] = np.asarray(used, np.int64)
        return batch


class Loader:
    """Iterator of host batches with a checkpointable position.

    Parameters
    ----------
    source : random-access dataset; ``source[i]`` -> dict with left/right uint8
        [H, W, 3], disp/valid float32 [H, W] (+ ``sparse``/``dilate`` flags).
    transform : ``transform(sample, rng) -> sample`` (e.g. the Augmentor) or None
        (then all samples must share one size).
    global_batch : batch size over all hosts; each host yields its share.
    workers : grain worker processes (0 = in this process).
    process_index, process_count : host sharding; default jax.process_index()/count().

    ``state()`` -> {"step", "epoch"}; ``Loader(..., state=s)`` or ``restore(s)``
    continues with exactly the batches that would have come next.
    """

    def __init__(self, source, transform=None, global_batch=8, seed=0, workers=0, process_index=None,
                 process_count=None, shuffle=True, buffer=2, state=None, num_steps=None):
        if process_index is None or process_count is None:
            import jax  # only the main process needs jax; workers get explicit numbers

            process_index = jax.process_index() if process_index is None else process_index
            process_count = jax.process_count() if process_count is None else process_count
        self.builder = BatchBuilder(source, transform, global_batch, seed, process_index, process_count, shuffle)
        self.workers, self.buffer = int(workers), int(buffer)
        self.num_steps = num_steps  # None = endless
        self._step = 0
        self._it = None
        if state is not None:
            self.restore(state)

    @property
    def steps_per_epoch(self):
        return self.builder.steps_per_epoch

    def state(self):
        """Position of the next batch: {"step": int, "epoch": int}."""
        return {"step": self._step, "epoch": self._step // self.steps_per_epoch}

    def restore(self, state):
        self.close()
        self._step = int(state["step"])

    def _start(self):
        import grain
        from absl import flags

        # grain reads absl flags; outside absl.app nobody has parsed them
        if not flags.FLAGS.is_parsed():
            flags.FLAGS.mark_as_parsed()

        stop = self.num_steps if self.num_steps is not None else 2**62
        # grain's default read options prefetch hundreds of elements in 16 threads; a batch
        # is already big, so keep one thread and a short queue
        read = grain.ReadOptions(num_threads=1, prefetch_buffer_size=self.buffer)
        ds = grain.MapDataset.range(self._step, stop).map(self.builder).to_iter_dataset(read)
        if self.workers > 0:
            opts = grain.MultiprocessingOptions(num_workers=self.workers, per_worker_buffer_size=self.buffer)
            ds = ds.mp_prefetch(opts, worker_init_fn=_worker_init)
        self._it = iter(ds)

    def __iter__(self):
        return self

    def __next__(self):
        if self._it is None:
            self._start()
        batch = next(self._it)
        self._step += 1
        # plain arrays: shared-memory blocks are then released as soon as grain drops them
        return {k: np.array(v) for k, v in batch.items()}

    def close(self):
        """Stop worker processes (a later next() starts them again at the saved step)."""
        if self._it is not None:
            closer = getattr(self._it, "close", None)
            if closer is not None:
                closer()
            self._it = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
