"""Adaptive iterations: iterations and time saved at a tolerance, and what it costs in EPE.

``python docs/adaptive_iterations.py [--tol 0.02 0.05 0.1] [--iters 32] [--pairs 8]``

For the Motorcycle pair (scikit-image's copy) and held-out synthetic pairs, each
tolerance runs ``predict(..., iters, tol)`` (the loop stops per image once its mean
|update| is below tol full-res px) beside the fixed ``iters`` scan; seconds are the
second of two calls (compiled), one JSON line per case.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np


def timed(fn):
    fn()
    t = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--checkpoint", default=None, help="default: the package's default weights")
    ap.add_argument("--tol", type=float, nargs="+", default=[0.02, 0.05, 0.1])
    ap.add_argument("--iters", type=int, default=32)
    ap.add_argument("--pairs", type=int, default=8, help="held-out synthetic pairs (256x512)")
    a = ap.parse_args(argv)
    import ps_jax
    from ps_jax.examples import load_motorcycle
    from ps_jax.metrics import image_metrics
    from train.data.synthetic import SyntheticStereo

    model = ps_jax.load_model(a.checkpoint)
    left, right, gt = load_motorcycle()
    known = np.isfinite(gt)
    cases = [("motorcycle", left, right, np.where(known, gt, 0.0), known)]
    ds = SyntheticStereo(256, 512, max_disp=52.0, length=a.pairs, seed=12345, photos="skimage")
    for i in range(a.pairs):
        s = ds[i]
        cases.append((f"synthetic{i}", s["left"], s["right"], s["disp"], s["valid"] > 0.5))
    rows = []
    for name, l, r, g, v in cases:
        full, t_full = timed(lambda: model.predict(l, r, a.iters))
        e_full = image_metrics(full, g, v, 2.0)
        for tol in a.tol:
            (d, used), t = timed(lambda: model.predict(l, r, a.iters, tol=tol))
            e = image_metrics(d, g, v, 2.0)
            row = dict(case=name, tol=tol, iters=a.iters, iters_used=used, s_fixed=round(t_full, 3),
                       s_adaptive=round(t, 3), epe_fixed=round(e_full.epe, 4), epe_adaptive=round(e.epe, 4),
                       bad2_fixed=round(e_full.bad, 2), bad2_adaptive=round(e.bad, 2))
            rows.append(row)
            print(json.dumps(row), flush=True)
    print("\n| set | tol (px) | iterations used (of %d) | s fixed | s adaptive | EPE fixed | EPE adaptive |" % a.iters)
    print("|---|---:|---:|---:|---:|---:|---:|")
    for tol in a.tol:
        for label, sel in (("Motorcycle", lambda r: r["case"] == "motorcycle"),
                           (f"synthetic ({a.pairs} pairs, mean)", lambda r: r["case"] != "motorcycle")):
            rs = [r for r in rows if r["tol"] == tol and sel(r)]
            m = lambda k: float(np.mean([r[k] for r in rs]))
            print(f"| {label} | {tol:g} | {m('iters_used'):.1f} | {m('s_fixed'):.2f} | {m('s_adaptive'):.2f} "
                  f"| {m('epe_fixed'):.3f} | {m('epe_adaptive'):.3f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
