"""The model of a command: loaded from ``--checkpoint`` (or the package weights)
with one-line errors, its banner, and the memory check of every input size."""

from __future__ import annotations

import time
from pathlib import Path

from .. import metrics
from .errors import CLIError


def load_model(args):
    """The model ``--checkpoint/--preset/--max-disp/--dtype`` name, through ``ps_jax.load_model``."""
    ckpt = args.checkpoint
    if ckpt is not None:
        p = Path(ckpt)
        if not p.exists():
            raise CLIError("checkpoint not found", p)
        if p.is_dir() and not any(p.iterdir()):
            raise CLIError("checkpoint folder is empty", p)
    import ps_jax

    where = ckpt if ckpt is not None else "package default weights"
    # load_model turns jax's persistent compilation cache on unless told not to
    extra = {"compilation_cache": False} if args.no_compilation_cache else {}
    if getattr(args, "input_scale", None) is not None:
        from ..input_scale import check_scale

        try:
            extra["input_scale"] = check_scale(args.input_scale)
        except ValueError as e:
            raise CLIError(str(e).replace("input_scale", "--input-scale")) from None
    if getattr(args, "polish", None) is not None:
        extra["polish"] = args.polish
    print(f"loading {where} ...", flush=True)
    t0 = time.perf_counter()
    try:
        model = ps_jax.load_model(path=ckpt, preset=args.preset, max_disp=args.max_disp, dtype=args.dtype, **extra)
    except FileNotFoundError as e:
        raise CLIError(e.strerror or str(e) or "file not found", e.filename or where) from None
    except (KeyboardInterrupt, MemoryError):
        raise
    except Exception as e:
        # any loader failure (bad format, missing or mis-shaped keys) is a bad-input error
        raise CLIError(f"cannot load checkpoint: {e}", where) from None
    print(f"loaded in {time.perf_counter() - t0:.1f} s", flush=True)
    if getattr(args, "iters", 0) is None:  # not given: the model's own count
        args.iters = int(getattr(model, "iters", 32))
    return model


def load_for_run(args, sizes: dict, max_memory: int | None):
    """Load the model, print its banner and check the memory of every input size.

    -> ``(model, model max_disp, the evaluation's mask limit, refused sizes)`` (see
    :func:`check_memory`; the limit is ``--eval-max-disp`` or the protocol's)."""
    model = load_model(args)
    for line in banner(model, args.dtype, args.iters):
        print(line, flush=True)
    model_max = model_max_disp(model)
    eval_max = args.eval_max_disp or metrics.protocol_max_disp(model_max)
    return model, model_max, eval_max, check_memory(model, sizes, max_memory, args.skip_bad)


def model_max_disp(model) -> float | None:
    """The model's cost-volume range in the input's pixels: its max_disp over its input
    scale (None for a model without a config)."""
    config = getattr(model, "config", None)
    max_disp = getattr(config, "max_disp", None)
    scale = float(getattr(model, "input_scale", 1.0))
    if max_disp is None or scale == 1:
        return max_disp
    return max_disp / scale


def banner(model, dtype: str, iters: int) -> list[str]:
    """The lines naming the model, its range, dtype and iterations (and a warning for untrained weights)."""
    name = getattr(model, "name", "model")
    scale = float(getattr(model, "input_scale", 1.0))
    at = f", input scale {scale:g}" if scale != 1 else ""
    at += ", polished" if getattr(model, "polish", None) is not None else ""
    top = model_max_disp(model)
    lines = [f"model: {name} (max_disp {top if top is None else f'{top:g}'}{at}, dtype {dtype}, iters {iters})"]
    if getattr(model, "trained", True) is False:
        lines.append("note: running with UNTRAINED weights: the disparities and scores are meaningless")
    return lines


def check_memory(model, sizes: dict, max_memory: int | None, skip_bad: bool) -> dict:
    """Check the memory estimate of every distinct image size before running.

    ``sizes`` maps ``(h, w)`` to the ``(name, file)`` of its first pair. Without
    ``--skip-bad`` the first refused size stops the run; with it, return
    ``{(h, w): message}`` of the refused sizes (every pair of such a size is skipped).
    A model without ``check_memory`` refuses nothing."""
    check = getattr(model, "check_memory", None)
    refused = {}
    if not callable(check):
        return refused
    for (h, w), (name, where) in sorted(sizes.items()):
        try:
            check(h, w, 1, max_memory)
        except ValueError as e:
            if not skip_bad:
                raise CLIError(str(e), where) from None
            refused[(h, w)] = str(e)
    return refused


def memory_lines(model, sizes: dict, scale: float) -> list[str]:
    """``running at H x W (--scale S): memory estimate ...`` for each size."""
    check = getattr(model, "check_memory", None)
    if not callable(check):
        return []
    from ..memory import format_bytes

    lines = []
    for (h, w) in sorted(sizes):
        try:
            need = check(h, w, 1, 1 << 62)  # the estimate only; the limit was checked before
        except ValueError:
            continue
        if isinstance(need, (int, float)):
            lines.append(f"running at {h} x {w} (--scale {scale:g}): memory estimate {format_bytes(need)}")
    return lines


def default_checkpoint(checkpoint: str | None) -> str | None:
    """``--checkpoint``, else the package's default weights file (for provenance)."""
    if checkpoint is not None:
        return checkpoint
    from .. import api

    p = api._default_weights()
    return None if p is None else str(p)
