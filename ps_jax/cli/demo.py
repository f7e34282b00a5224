"""``ps-jax demo``: the Middlebury Motorcycle pair that scikit-image ships, with
its score, pictures and timing."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .. import colormap, fileio, metrics
from ..evaluation import Runner
from ..examples import load_motorcycle
from . import loading, options, outputs
from .errors import CLIError, Skips, warn_saturated


def add_parser(sub) -> None:
    p = sub.add_parser("demo", help="run on the Middlebury Motorcycle pair shipped with scikit-image")
    options.model_args(p)
    p.add_argument("--out", default="ps_jax_demo", help="output folder (default ps_jax_demo)")
    p.add_argument("--color", choices=("jet", "turbo"), default="jet", help="colour map of the picture (default jet)")
    p.add_argument("--time", action="store_true",
                   help="run the pair a second time to report the steady-state time without compilation")
    options.picture_args(p, log_error=False)
    p.set_defaults(func=run)


def run(args) -> int:
    """``ps-jax demo``: predict the Motorcycle pair, write its files, print EPE and Bad-2."""
    out = Path(args.out)
    outputs.check_writable(out)
    try:
        left, right, gt = load_motorcycle()
    except ImportError as e:
        raise CLIError(str(e)) from None
    model = loading.load_model(args)
    for line in loading.banner(model, args.dtype, args.iters):
        print(line, flush=True)
    model_max = loading.model_max_disp(model)
    max_disp = metrics.protocol_max_disp(model_max)
    # a second run only measures the steady-state time: done on request
    runner = Runner(model, args.iters, retime=args.time, log=lambda line: print(line, flush=True))
    try:
        disp, _ = runner(left, right)
    except ValueError as e:
        raise CLIError(str(e), "motorcycle") from None
    skips = Skips(False)
    if not skips.check_finite("motorcycle", disp, "motorcycle"):
        return skips.exit_code()
    warn_saturated("motorcycle", disp, model_max)
    valid = np.isfinite(gt).astype(np.float32)
    threshold = 2.0
    files = outputs.write_outputs(out, "motorcycle", disp, ["pfm", "png16"], args.color, (gt, valid), threshold,
                                  max_disp, vmin=args.vmin, vmax=args.vmax, colorbar=args.colorbar)
    if args.side_by_side:
        lo, hi = colormap.color_range(disp, args.vmin, args.vmax, (gt, valid))
        side = out / "motorcycle_side.png"
        fileio.write_png(side, colormap.side_by_side(left, fileio.colorize(disp, cmap=args.color, vmin=lo, vmax=hi),
                                                     colormap.kitti_error_map(disp, gt, valid)))
        files.append(side)
    r = metrics.image_metrics(disp, gt, valid, threshold, max_disp, name="motorcycle")
    h, w = left.shape[:2]
    print(f"Motorcycle (Middlebury 2014, {h} x {w}, from scikit-image): "
          f"{r.valid_pixels} valid GT pixels below max_disp {max_disp}")
    if r.excluded:
        print("EPE: n/a, Bad-2: n/a (no valid pixel)")
    else:
        print(f"EPE: {r.epe:.3f} px, Bad-2: {r.bad:.2f} %")
    for line in runner.report():
        print(line)
    for f in files:
        print(f"wrote {f}")
    return 0
