"""Peak resident memory of one inference process: load a `.safetensors` checkpoint with
`ps_jax.load_model`, predict one pair, exit.

``python bench/peak_memory.py --preset vitl --size 256 512 [--iters 32] [--checkpoint C]``

Without --checkpoint, random weights of the preset are written to a temporary
`.safetensors` first, by a child process of its own: the kernel's peak RSS of a child
includes what it inherited from its parent before `exec`, so this process stays small.
Each case runs in a fresh child process, whose peak RSS the kernel reports when it
exits (`wait4`): once with an empty compilation cache (the process compiles) and once
more with that cache filled (a second process at a shape already seen, which loads the
executable). One JSON line per run.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

WRITE_RANDOM = """
import sys
from ps_jax import bench, convert
from ps_jax.config import get_config
cfg = get_config(sys.argv[1])
convert.save_torch(sys.argv[2], bench.random_params(cfg), cfg=cfg)
"""

CHILD = """
import sys, numpy as np, ps_jax
path, preset, h, w, iters = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), int(sys.argv[5])
model = ps_jax.load_model(path, preset=preset)
rng = np.random.default_rng(0)
left = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
right = np.roll(left, -8, axis=1)
d = model.predict(left, right, iters)
assert np.all(np.isfinite(d)), "non-finite disparity"
"""


def run_child(args, env):
    """-> (exit code, peak RSS MB, wall seconds) of one child process."""
    t = time.perf_counter()
    p = subprocess.Popen([sys.executable, "-c", CHILD] + [str(a) for a in args], env=env)
    _, status, usage = os.wait4(p.pid, 0)
    return os.waitstatus_to_exitcode(status), usage.ru_maxrss / 1024.0, time.perf_counter() - t


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="vitl")
    ap.add_argument("--size", type=int, nargs=2, default=[256, 512], metavar=("H", "W"))
    ap.add_argument("--iters", type=int, default=32)
    ap.add_argument("--checkpoint", default=None, help="a .safetensors file (default: random weights)")
    a = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        ckpt = a.checkpoint
        env = dict(os.environ, XDG_CACHE_HOME=str(Path(tmp) / "cache"), PS_JAX_COMPILATION_CACHE="1")
        env["PYTHONPATH"] = os.pathsep.join([str(Path(__file__).resolve().parents[1])]
                                            + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
        if ckpt is None:
            ckpt = str(Path(tmp) / f"random_{a.preset}.safetensors")
            subprocess.run([sys.executable, "-c", WRITE_RANDOM, a.preset, ckpt], env=env, check=True)
        for cache in ("empty", "filled"):
            rc, rss, wall = run_child([ckpt, a.preset, a.size[0], a.size[1], a.iters], env)
            print(json.dumps(dict(preset=a.preset, size=a.size, iters=a.iters, compilation_cache=cache,
                                  peak_rss_mb=round(rss, 1), wall_s=round(wall, 2), exit_code=rc)), flush=True)
            if rc:
                return rc
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
