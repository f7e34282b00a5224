"""``ps-jax infer``: disparity (and depth, point clouds, pictures, scores) for the
pairs named on the command line."""

from __future__ import annotations

import glob
import math
from pathlib import Path

from .. import colormap, geometry, metrics
from ..evaluation import Runner
from ..progress import Progress
from . import inputs, loading, options, outputs
from .errors import BAD_INPUT, CLIError, Skips, as_bad_input, warn_saturated


def add_parser(sub) -> None:
    p = sub.add_parser("infer", help="predict disparity for stereo pairs",
                       description="Predict disparity for LEFT RIGHT files, two folders/globs, or one folder of "
                                   "im0.png/im1.png scenes or a KITTI folder (image_2/image_3).")
    p.add_argument("inputs", nargs="+", metavar="INPUT",
                   help="LEFT RIGHT image files, two folders or globs, or one folder (scenes or KITTI)")
    options.model_args(p)
    p.add_argument("--out", default="ps_jax_output", help="output folder (default ps_jax_output)")
    p.add_argument("--format", default="pfm,png16", help="comma list of pfm, png16, npy, or none (default pfm,png16)")
    p.add_argument("--color", choices=("jet", "turbo", "none"), default="jet", help="colour picture (default jet)")
    p.add_argument("--gt", default=None, help="ground truth (.pfm/.png/.npy file, folder or glob) for error maps")
    p.add_argument("--threshold", type=float, default=3.0, help="bad-pixel threshold for --gt (default 3)")
    p.add_argument("--no-retime", action="store_true",
                   help="do not rerun the first pair of each padded shape (its time then includes compilation)")
    p.add_argument("--no-gt", action="store_true",
                   help="ignore ground truth found beside the images (disp0GT.pfm, KITTI disp_occ_0/)")
    options.picture_args(p)
    g = p.add_argument_group("depth and point clouds")
    g.add_argument("--intrinsics", default=None, metavar="K",
                   help="fx,fy,cx,cy, or a file with a 3x3 K matrix, a Middlebury calib.txt or a KITTI calibration "
                        "(default with --depth/--ply: calib.txt or the KITTI calibration beside the images)")
    g.add_argument("--baseline", type=float, default=None, metavar="B",
                   help="stereo baseline in metres (depth comes in its unit); overrides the calibration file's")
    g.add_argument("--depth", action="store_true",
                   help="write depth = fx * B / disparity (implied by --intrinsics or --depth-format)")
    g.add_argument("--depth-format", default=None, metavar="FMTS",
                   help="comma list of npy, pfm (float32 metres, no depth: NaN / inf), png16 (uint16 millimetres, "
                        "0 = no depth); default npy")
    g.add_argument("--ply", action="store_true", help="write a coloured binary point cloud NAME.ply")
    g.add_argument("--max-depth", type=float, default=None, metavar="M",
                   help="leave points farther than this (metres) out of the point cloud")
    g.add_argument("--ply-stride", type=int, default=1, metavar="N",
                   help="keep every N-th pixel in each direction in the point cloud (default 1)")
    p.add_argument("--scale", type=float, default=None, metavar="S",
                   help="run at S times the resolution (0 < S <= 1) and upsample the disparity back, values "
                        "times 1/S; prints the memory estimate at the scaled size")
    options.safety_args(p)
    p.set_defaults(func=run)


def check_scale(scale: float | None) -> float | None:
    if scale is None or scale == 1:
        return None
    if not (math.isfinite(scale) and 0 < scale <= 1):
        raise CLIError(f"--scale must be in (0, 1], got {scale:g}")
    return scale


def run(args) -> int:
    """``ps-jax infer``: check every input and output, load the model, predict, write, score."""
    formats = outputs.parse_formats(args.format)
    depth_formats = outputs.depth_formats(args)
    scale = check_scale(args.scale)
    if args.ply_stride < 1:
        raise CLIError("--ply-stride must be at least 1")
    if args.max_depth is not None and not args.max_depth > 0:
        raise CLIError("--max-depth must be positive")
    out = Path(args.out)
    max_pixels = inputs.pixel_cap(args)
    max_memory = inputs.parse_bytes(args.max_memory) if args.max_memory else None
    if out.exists() and not out.is_dir():
        raise CLIError("output path exists and is not a folder", out)
    pairs = inputs.resolve_pairs(args.inputs)
    if args.gt:
        inputs.attach_gt(pairs, args.gt)
    elif args.no_gt:
        for pair in pairs:
            pair.gt = None
    geo = bool(depth_formats or args.ply)
    calibs = inputs.calibrations(args, pairs, geo)
    input_files = [p for pair in pairs for p in (pair.left, pair.right, pair.gt) if p is not None]
    patterns = [x for x in list(args.inputs) + ([args.gt] if args.gt else []) if glob.has_magic(x)]
    planned, extras = [], {}
    for pair in pairs:
        planned += outputs.planned_outputs(out, pair.name, formats, args.color, pair.gt is not None)
        extras[pair.name] = outputs.extra_outputs(out, pair.name, args, depth_formats, geo, pair.gt is not None)
        planned += list(extras[pair.name].values())
    outputs.check_outputs(planned, input_files, patterns)
    outputs.check_writable(out)
    for pair in pairs:
        if pair.auto_gt:
            print(f"{pair.name}: ground truth {pair.gt}", flush=True)
    # every input is read once before the (slow) model load so bad input fails fast
    skips = Skips(args.skip_bad)
    good, sizes = [], {}
    for pair in pairs:
        try:
            left, _, _ = inputs.read_inputs(pair, max_pixels)
            inputs.check_range(left, pair.left, args.strict_range)
            if pair.name in calibs:
                try:
                    geometry.check_size(calibs[pair.name], left.shape[1])
                except geometry.CalibrationError as e:
                    raise CLIError(e.problem, e.path or pair.left) from None
        except BAD_INPUT as e:
            skips.bad(pair.name, e, len(pairs))
            continue
        good.append(pair)
        run_shape = colormap.scaled_shape(*left.shape[:2], scale) if scale else left.shape[:2]
        sizes.setdefault(run_shape, (pair.name, pair.left))
    if not good:
        raise CLIError(f"none of the {len(pairs)} pairs can be read")
    model, model_max, eval_max, refused = loading.load_for_run(args, sizes, max_memory)
    if scale:
        for line in loading.memory_lines(model, sizes, scale):
            print(line, flush=True)
    bar = Progress(len(good), "infer")
    runner = Runner(model, args.iters, retime=not args.no_retime, log=bar.print, refused=refused,
                    max_memory=max_memory)
    acc = metrics.MetricAccumulator(args.threshold, eval_max)
    n_files = n_pairs = 0
    try:
        for pair in good:
            try:
                left, right, gt = inputs.read_inputs(pair, max_pixels)
                run_l, run_r = left, right
                if scale:
                    shape = colormap.scaled_shape(*left.shape[:2], scale)
                    run_l, run_r = colormap.resize_image(left, shape), colormap.resize_image(right, shape)
                compiled = runner.compiled_total()
                disp, _ = runner(run_l, run_r)
                compiled = runner.compiled_total() - compiled
            except (*BAD_INPUT, ValueError) as e:  # an unreadable file, or the model refused the pair
                skips.bad(pair.name, as_bad_input(e, pair.left), len(pairs))
                continue
            if not skips.check_finite(pair.name, disp, pair.left):
                bar.update(pair.name, compiled)
                continue
            warn_saturated(pair.name, disp, model_max, bar.clear)
            if scale:
                disp = colormap.upsample_disparity(disp, left.shape[:2])
            n_files += len(outputs.write_outputs(out, pair.name, disp, formats, args.color, gt, args.threshold,
                                                 eval_max, vmin=args.vmin, vmax=args.vmax, colorbar=args.colorbar))
            n_files += outputs.write_extras(extras[pair.name], disp, left, gt, calibs.get(pair.name), args,
                                            args.color, bar)
            n_pairs += 1
            if gt is not None:
                r = acc.add(pair.name, disp, gt[0], gt[1])
                if r.excluded:
                    bar.print(f"{pair.name}: no valid ground-truth pixel")
                else:
                    bar.print(f"{pair.name}: EPE {r.epe:.3f} px, Bad-{args.threshold:g} {r.bad:.2f} %")
            bar.update(pair.name, compiled)
    finally:
        bar.clear()
    print(f"wrote {n_files} files for {n_pairs} of {len(pairs)} pair(s) to {out}")
    if any(p.gt is not None for p in good) and n_pairs > 1:
        s = acc.summary()
        if s.images:
            print(f"mean over {s.images} image(s): EPE {s.epe:.3f} px, Bad-{args.threshold:g} {s.bad:.2f} %")
    for line in runner.report():
        print(line)
    return skips.exit_code()
