"""``ps-jax eval``: the benchmark datasets under the original protocol, through
:func:`ps_jax.evaluation.evaluate`; a markdown table, ``summary.json``,
``per_image.csv``, saved pictures and submission files."""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path
from typing import Sequence

import numpy as np

from .. import colormap, datasets, fileio, metrics, protocol, provenance
from .. import submission as sub_mod
from ..evaluation import Runner, evaluate
from ..progress import Progress
from . import inputs, loading, options, outputs
from .errors import BAD_INPUT, CLIError, Skips, as_bad_input, warn_saturated

_SUBMISSION_FOR = {"kitti": ("KITTI2012", "KITTI2015"),
                   "middlebury": ("Middlebury", "MiddleburyF", "MiddleburyH", "MiddleburyQ"), "eth3d": ("ETH3D",)}
CSV_COLUMNS = ["dataset", "name", "epe", "bad", "valid_pixels", "excluded", "seconds", "status", "d1"]


def add_parser(sub) -> None:
    p = sub.add_parser("eval", help="evaluate on benchmark datasets (original protocol)",
                       description="Datasets: " + ", ".join(protocol.EVAL_CONFIGS))
    options.model_args(p)
    p.add_argument("--dataset", required=True, help="comma list of " + ", ".join(protocol.EVAL_CONFIGS)
                   + " (Middlebury is MiddEval3 at H; MiddleburyF/H/Q pick the resolution)")
    p.add_argument("--resolution", choices=datasets.MIDDEVAL3_RESOLUTIONS, default=None,
                   help="MiddEval3 resolution for --dataset Middlebury: F (full), H (half, default) or Q (quarter)")
    p.add_argument("--root", action="append", required=True,
                   help="dataset root; repeat as NAME=PATH for different datasets")
    p.add_argument("--mask", choices=("all", "noc"), default=None, help="override the default mask")
    p.add_argument("--threshold", type=float, default=None, help="override the default bad-pixel threshold")
    p.add_argument("--split", default=None, help="override the split (e.g. testing, test: no metrics)")
    p.add_argument("--limit", type=int, default=None, help="only the first N images of each dataset")
    p.add_argument("--out", default=None, help="folder for summary.json, per_image.csv and saved pictures")
    p.add_argument("--save-pred", action="store_true", help="save predictions as PFM")
    p.add_argument("--save-color", action="store_true", help="save colour pictures")
    p.add_argument("--color", choices=("jet", "turbo"), default="jet", help="colour map of --save-color (default jet)")
    p.add_argument("--save-errormap", action="store_true", help="save bad-pixel pictures")
    p.add_argument("--submission", choices=sub_mod.SUBMISSION_KINDS, default=None,
                   help="also write benchmark submission files")
    p.add_argument("--method", default="PromptStereo", help="method name in Middlebury file names")
    p.add_argument("--no-retime", action="store_true",
                   help="do not rerun the first image of each padded shape")
    options.safety_args(p)
    p.set_defaults(func=run)


def _parse_roots(values: Sequence[str], names: Sequence[str]) -> dict[str, Path]:
    default = None
    named = {}
    for v in values:
        key, sep, rest = v.partition("=")
        if sep and not Path(v).exists():
            try:
                named[protocol.eval_config(key).name] = Path(rest)
            except ValueError as e:
                raise CLIError(f"--root {v}: {e}") from None
        else:
            default = Path(v)
    roots = {}
    for n in names:
        r = named.get(n, default)
        if r is None:
            raise CLIError(f"no --root given for {n} (use --root PATH or --root {n}=PATH)")
        roots[n] = r
    return roots


def _finite_or_none(x):
    return x if isinstance(x, (int, float)) and math.isfinite(x) else None


def _fmt(x, nd: int) -> str:
    return "n/a" if x is None else f"{x:.{nd}f}"


def _with_resolution(name: str, resolution: str | None) -> str:
    """``Middlebury`` + ``--resolution Q`` -> ``MiddleburyQ``; other datasets have no resolution option."""
    if resolution is None:
        return name
    base = name[:-1] if name in {f"Middlebury{r}" for r in datasets.MIDDEVAL3_RESOLUTIONS} else name
    if base != "Middlebury":
        raise CLIError(f"--resolution applies to the Middlebury (MiddEval3) dataset, not {name}")
    return f"Middlebury{resolution}"


def _dataset_names(args) -> list[str]:
    try:
        names = [_with_resolution(protocol.eval_config(n.strip()).name, args.resolution)
                 for n in args.dataset.split(",") if n.strip()]
    except ValueError as e:
        raise CLIError(str(e)) from None
    if not names:
        raise CLIError("no dataset named")
    if args.submission:
        bad = [n for n in names if n not in _SUBMISSION_FOR[args.submission]]
        if bad:
            raise CLIError(f"--submission {args.submission} does not apply to {', '.join(bad)}")
    return names


def _entries(dataset, limit):
    return dataset.entries[:limit] if limit else dataset.entries


def _plan(args, out, names, built) -> dict:
    """Refuse names the submission writer rejects and outputs over inputs, before any work;
    -> the submission writer of each dataset."""
    writers = {}
    planned, input_files = [], []
    for n, dataset in zip(names, built):
        entries = _entries(dataset, args.limit)
        for e in entries:
            input_files.extend(p for p in (e.left, e.right, e.gt, e.mask) if p is not None)
        if out is None:
            continue
        if args.submission:
            opts = {}
            if args.submission == "middlebury":
                opts = {"method": args.method, "split": args.split or "training",
                        "resolution": protocol.eval_config(n).kwargs.get("resolution", "H")}
            writers[n] = sub_mod.SubmissionWriter(args.submission, out / n / "submission", **opts)
        for e in entries:
            if args.save_pred:
                planned.append(out / n / "pred" / f"{e.name}.pfm")
            if args.save_color:
                planned.append(out / n / "color" / f"{e.name}.png")
            if args.save_errormap and e.gt is not None:
                planned.append(out / n / "errormap" / f"{e.name}.png")
            if n in writers:
                try:
                    planned.extend(writers[n].paths(e.name))
                except ValueError as err:
                    raise CLIError(f"--submission {args.submission}: {err}", e.left) from None
    if out is not None:
        planned += [out / "summary.json", out / "per_image.csv"]
        outputs.check_outputs(planned, input_files)
        outputs.check_writable(out)
    return writers


def _save(args, out, n, x, thr, eval_max, writer) -> None:
    """The pictures and submission files of one finite prediction."""
    s, disp = x.sample, x.pred
    if args.save_pred:
        fileio.write_pfm(out / n / "pred" / f"{s.name}.pfm", disp)
    if args.save_color:
        lo, hi = colormap.color_range(disp, gt=None if s.disp is None else (s.disp, s.valid))
        fileio.write_png(out / n / "color" / f"{s.name}.png", fileio.colorize(disp, cmap=args.color, vmin=lo, vmax=hi))
    if args.save_errormap and s.disp is not None:
        fileio.write_png(out / n / "errormap" / f"{s.name}.png",
                         fileio.error_map(disp, s.disp, s.valid, thr, max_disp=eval_max))
    if writer is not None:
        writer.add(s.name, disp, x.seconds)


def _write_files(out, model, args, results, rows, complete) -> None:
    summary = {
        "model": {"name": getattr(model, "name", None), "checkpoint": args.checkpoint,
                  "trained": getattr(model, "trained", None), "dtype": args.dtype,
                  "max_disp": loading.model_max_disp(model)},
        "iters": args.iters,
        "provenance": provenance.record(model, loading.default_checkpoint(args.checkpoint)),
        "complete": complete,
        "datasets": results,
    }
    fileio.write_text(out / "summary.json", json.dumps(summary, indent=2, allow_nan=False) + "\n")
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=CSV_COLUMNS, lineterminator="\n")
    w.writeheader()
    for row in rows:
        w.writerow({k: ("" if row[k] is None else row[k]) for k in CSV_COLUMNS})
    fileio.write_text(out / "per_image.csv", buf.getvalue())
    print(f"wrote {out / 'summary.json'} and {out / 'per_image.csv'}")


def _print_table(results: dict) -> None:
    print()
    print("| Dataset | Mask | Images | Excluded | Skipped | EPE (px) | Bad (%) | Threshold (px) | D1 (%) | s/image |")
    print("|---|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for n, r in results.items():
        print(f"| {n} | {r['mask'] or 'n/a'} | {r['scored_images']}/{r['images']} | {len(r['excluded'])} | "
              f"{len(r['skipped'])} | {_fmt(r['epe'], 3)} | {_fmt(r['bad'], 2)} | {r['threshold']:g} | "
              f"{_fmt(r['d1'], 2)} | {_fmt(r['seconds_per_image'], 3)} |")
    print()


def run(args) -> int:
    """``ps-jax eval``: check the datasets and outputs, read every sample, load the model, evaluate."""
    names = _dataset_names(args)
    out = Path(args.out) if args.out else None
    if out is None and (args.save_pred or args.save_color or args.save_errormap or args.submission):
        raise CLIError("--save-pred, --save-color, --save-errormap and --submission need --out")
    if out is not None and out.exists() and not out.is_dir():
        raise CLIError("output path exists and is not a folder", out)
    max_pixels = inputs.pixel_cap(args)
    max_memory = inputs.parse_bytes(args.max_memory) if args.max_memory else None
    roots = _parse_roots(args.root, names)
    built = []
    for n in names:
        try:
            d = protocol.build(n, roots[n], mask=args.mask, split=args.split)
        except datasets.DatasetError:
            raise
        except ValueError as e:
            raise CLIError(str(e), roots[n]) from None
        d.max_pixels = max_pixels
        built.append(d)
    writers = _plan(args, out, names, built)
    # read every sample (images, ground truth, masks) before the model load
    skips = Skips(args.skip_bad)
    total = sum(len(_entries(d, args.limit)) for d in built)
    todo, sizes = [], {}
    for n, dataset in zip(names, built):
        keep = []
        for i, e in enumerate(_entries(dataset, args.limit)):
            try:
                s = dataset[i]
                inputs.check_range(s.left, e.left, args.strict_range)
            except BAD_INPUT as err:
                skips.bad(f"{n}/{e.name}", err, total)
                continue
            keep.append(i)
            sizes.setdefault(s.left.shape[:2], (f"{n}/{e.name}", e.left))
        todo.append(keep)
    if not any(todo):
        raise CLIError(f"none of the {total} samples can be read")
    model, model_max, eval_max, refused = loading.load_for_run(args, sizes, max_memory)
    runner = Runner(model, args.iters, retime=not args.no_retime, refused=refused, max_memory=max_memory)
    results, rows = {}, []
    for n, dataset, keep in zip(names, built, todo):
        cfg = protocol.eval_config(n)
        thr = args.threshold if args.threshold is not None else cfg.threshold
        acc = metrics.MetricAccumulator(thr, eval_max)
        entries = _entries(dataset, args.limit)
        n_compile, t_start = len(runner.compile_s), len(runner.times)
        nonfinite = []
        bar = Progress(len(keep), n)
        runner.log = bar.print

        def on_bad(i, err):
            skips.bad(f"{n}/{entries[i].name}", as_bad_input(err, entries[i].left), total)

        try:
            for x in evaluate(model, dataset, iters=args.iters, threshold=thr, max_disp=eval_max, indices=keep,
                              runner=runner, scores=acc, on_bad=on_bad):
                s, r = x.sample, x.result
                where = entries[x.index].left
                if not skips.check_finite(f"{n}/{s.name}", x.pred, where):
                    nonfinite.append(s.name)
                else:
                    warn_saturated(f"{n}/{s.name}", x.pred, model_max, bar.clear)
                row = {"dataset": n, "name": s.name, "epe": None, "bad": None, "valid_pixels": None,
                       "excluded": None, "seconds": x.seconds, "status": "ok" if x.finite else "nonfinite",
                       "d1": None}
                if r is not None:
                    # a non-finite prediction is scored as it is: infinite error inside the mask
                    row.update(epe=r.epe, bad=r.bad, valid_pixels=r.valid_pixels, excluded=r.excluded, d1=r.d1)
                    if r.excluded:
                        bar.print(f"{n}/{s.name}: no valid pixel, excluded from the mean")
                rows.append(row)
                if out is not None and x.finite:
                    _save(args, out, n, x, thr, eval_max, writers.get(n))
                bar.update(s.name, x.compile_seconds)
        finally:
            bar.clear()
        summ = acc.summary()
        times = runner.times[t_start:]
        if summ.images:
            # the original's log line, for side-by-side comparison
            print(f"{n}/EPE: {summ.epe:.2f}, {n}/Bad {thr:g}px: {summ.bad:.2f}, {n}/D1: {summ.d1:.2f}")
        results[n] = {
            "root": str(roots[n]),
            "split": args.split,
            "mask": (args.mask or cfg.mask) if cfg.mask else None,
            "threshold": thr,
            "max_disp": eval_max,
            "model_max_disp": model_max,
            "images": len(entries),
            "scored_images": summ.images,
            "excluded": summ.excluded,
            "skipped": [x for x in skips.skipped if x["name"].startswith(n + "/")],
            "nonfinite": nonfinite,
            "epe": _finite_or_none(summ.epe),
            "bad": _finite_or_none(summ.bad),
            "d1": _finite_or_none(summ.d1),
            "seconds_per_image": float(np.mean(times)) if times else None,
            "compile_seconds": {f"{h}x{w}": s for (h, w), s in list(runner.compile_s.items())[n_compile:]},
        }
    _print_table(results)
    for line in runner.report():
        print(line)
    if out is not None:
        _write_files(out, model, args, results, rows, not (skips.skipped or skips.nonfinite))
    return skips.exit_code()
