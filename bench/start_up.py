"""Time to the first disparity of a fresh process, by stage.

``python bench/start_up.py [--checkpoint C] [--size 375 741] [--iters 8] [--runs 3]``

Each run is a new Python process that imports ps_jax, calls `load_model` (without
--checkpoint: the package's default weights) and predicts one random pair twice. All
processes share one fresh cache folder (`XDG_CACHE_HOME` in a temporary directory):
the first fills the compilation and trace caches, the next `--runs` are second
processes at a shape already seen. One JSON line per process: seconds to import, to
load, of the first and the second predict, their sum to the first disparity, jax's
compilation-cache hits and misses, and the jax monitoring durations above 0.05 s
(tracing, lowering, backend compile or executable load). XLA_FLAGS and the rest of
the environment are passed on as they are.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

CHILD = r"""
import time; t0 = time.perf_counter()
import json, sys
import jax, numpy as np
events, durs = {}, {}
jax.monitoring.register_event_listener(lambda n, **k: events.__setitem__(n, events.get(n, 0) + 1))
jax.monitoring.register_event_duration_secs_listener(lambda n, d, **k: durs.__setitem__(n, durs.get(n, 0.0) + d))
import ps_jax, ps_jax.xla_options
t1 = time.perf_counter()
model = ps_jax.load_model(sys.argv[1] or None)
t2 = time.perf_counter()
h, w, iters = int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
left = np.random.default_rng(0).integers(0, 256, (h, w, 3), dtype=np.uint8)
right = np.roll(left, -8, axis=1)
d = model.predict(left, right, iters)
t3 = time.perf_counter()
model.predict(left, right, iters)
t4 = time.perf_counter()
assert np.all(np.isfinite(d)), "non-finite disparity"
print(json.dumps(dict(import_s=round(t1 - t0, 3), load_s=round(t2 - t1, 3), first_predict_s=round(t3 - t2, 3),
                      second_predict_s=round(t4 - t3, 3), to_first_disparity_s=round(t3 - t0, 3),
                      cache_hits=events.get("/jax/compilation_cache/cache_hits", 0),
                      cache_misses=events.get("/jax/compilation_cache/cache_misses", 0),
                      flax_imported="flax" in sys.modules,
                      xla_options=dict(ps_jax.xla_options.compiler_options(model.config)),
                      durations={k: round(v, 3) for k, v in durs.items() if v > 0.05})))
"""


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", default="", help="weights to load (default: the package's default weights)")
    ap.add_argument("--size", type=int, nargs=2, default=[375, 741], metavar=("H", "W"))
    ap.add_argument("--iters", type=int, default=8)
    ap.add_argument("--runs", type=int, default=3, help="second processes after the one that fills the caches")
    a = ap.parse_args(argv)
    root = str(Path(__file__).resolve().parents[1])
    with tempfile.TemporaryDirectory() as tmp:
        env = dict(os.environ, XDG_CACHE_HOME=str(Path(tmp) / "cache"), PS_JAX_COMPILATION_CACHE="1")
        env.pop("JAX_COMPILATION_CACHE_DIR", None)  # a folder of the user's would turn the trace cache off
        env["PYTHONPATH"] = os.pathsep.join([root] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
        for i in range(1 + a.runs):
            r = subprocess.run([sys.executable, "-c", CHILD, a.checkpoint, str(a.size[0]), str(a.size[1]),
                                str(a.iters)], env=env, capture_output=True, text=True)
            if r.returncode:
                sys.stderr.write(r.stderr[-2000:])
                return r.returncode
            row = json.loads(r.stdout.strip().splitlines()[-1])
            print(json.dumps(dict(process="fills the caches" if i == 0 else f"second {i}", size=a.size,
                                  iters=a.iters, **row)), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
