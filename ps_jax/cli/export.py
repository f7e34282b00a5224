"""``ps-jax export``: the whole inference at one size as a ``jax.export`` artefact."""

from __future__ import annotations

from pathlib import Path

from .. import export as export_lib
from . import loading, options
from .errors import CLIError


def add_parser(sub) -> None:
    p = sub.add_parser("export", help="write the inference at one size as a jax.export artefact",
                       description="Write OUT/ (exported.bin, weights.safetensors, meta.json): the whole "
                                   "inference, padding included, for float32 [B,H,W,3] inputs of exactly that "
                                   "size; run it with ps_jax.load_exported(OUT) or jax.export.deserialize.")
    options.model_args(p)
    p.add_argument("--size", required=True, metavar="HxW", help="input height x width, e.g. 384x768")
    p.add_argument("--batch", type=int, default=1, help="batch size of the artefact (default 1)")
    p.add_argument("--platform", default=None,
                   help="comma list of platforms to lower for, e.g. cpu,cuda (default: this machine's)")
    p.add_argument("out", metavar="OUT", help="output folder (must not exist)")
    p.set_defaults(func=run)


def run(args) -> int:
    """``ps-jax export``: load the model and write the artefact folder."""
    try:
        h, w = (int(v) for v in args.size.lower().split("x"))
    except ValueError:
        raise CLIError(f"--size must be HxW (e.g. 384x768), got {args.size!r}") from None
    out = Path(args.out)
    if out.exists():
        raise CLIError("output exists, not overwriting", out)
    model = loading.load_model(args)
    platforms = [p.strip() for p in args.platform.split(",") if p.strip()] if args.platform else None
    try:
        export_lib.save_exported(out, model, h, w, batch=args.batch, iters=args.iters, platforms=platforms)
    except ValueError as e:
        raise CLIError(str(e), out) from None
    print(f"wrote {out}: inputs float32 [{args.batch},{h},{w},3], {args.iters} iterations, "
          f"dtype {args.dtype}", flush=True)
    return 0
