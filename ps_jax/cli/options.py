"""Command-line options the commands share: the model, input safety and pictures."""

from __future__ import annotations

import argparse

from .. import fileio, metrics


def _preset_names() -> list[str]:
    from ..config import PRESETS

    return sorted(PRESETS)


def model_args(p: argparse.ArgumentParser, required: bool = False) -> None:
    p.add_argument("--checkpoint", required=required, default=None,
                   help="weights (.safetensors or converted folder); default: the package weights")
    p.add_argument("--preset", default=None, choices=_preset_names(), metavar="NAME",
                   help="model preset when the checkpoint does not imply one: " + ", ".join(_preset_names()))
    p.add_argument("--max-disp", type=int, default=None, help="override the cost-volume max disparity")
    p.add_argument("--dtype", choices=("float32", "bfloat16"), default="float32", help="compute dtype")
    p.add_argument("--input-scale", type=float, default=None, metavar="S",
                   help="resize the pair by S before the network, the disparity back after it "
                        "(default: 1.25 for the package weights, 1 for a --checkpoint)")
    p.add_argument("--polish", action=argparse.BooleanOptionalAction, default=None,
                   help="polish the disparity at the input's resolution (ps_jax.polish; default: on for the "
                        "package weights, off for a --checkpoint)")
    p.add_argument("--iters", type=int, default=None,
                   help="refinement iterations (default: 16 for the package weights, 32 for a --checkpoint)")
    p.add_argument("--no-compilation-cache", action="store_true",
                   help="do not use the persistent compilation cache (~/.cache/ps-jax/xla; "
                        "also PS_JAX_COMPILATION_CACHE=0)")


def safety_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--skip-bad", action="store_true",
                   help="report and skip unreadable or mismatched inputs instead of stopping; exit code 3 at the "
                        "end if anything was skipped")
    p.add_argument("--max-memory", default=None,
                   help="refuse sizes whose estimated memory exceeds this (e.g. 16G; default: available memory)")
    p.add_argument("--max-megapixels", type=float, default=None,
                   help=f"refuse images whose header declares more pixels (default {fileio.MAX_PIXELS / 1e6:g})")
    p.add_argument("--strict-range", action="store_true",
                   help="refuse (instead of warning about) images whose values are all 0 or 1")
    p.add_argument("--eval-max-disp", type=float, default=None,
                   help="ground truth at or above this is not scored (default: the protocol's "
                        f"{metrics.PROTOCOL_MAX_DISP}, or the model's max_disp if larger)")


def picture_args(p: argparse.ArgumentParser, log_error: bool = True) -> None:
    g = p.add_argument_group("pictures")
    g.add_argument("--vmin", type=float, default=None,
                   help="disparity at the bottom of the colour map (default: the ground truth's minimum, else "
                        "the prediction's 1st percentile)")
    g.add_argument("--vmax", type=float, default=None,
                   help="disparity at the top of the colour map (default: the ground truth's maximum, else the "
                        "prediction's 99th percentile)")
    g.add_argument("--colorbar", action="store_true", help="add a colour bar with its range to the colour picture")
    g.add_argument("--side-by-side", action="store_true",
                   help="also write NAME_side.png: left image | disparity | KITTI log-colour error (with ground truth)")
    if not log_error:
        return
    g.add_argument("--log-error", action="store_true",
                   help="also write NAME_error_log.png, KITTI's log-colour error map (blue small, red: error > 3 px "
                        "and > 5 %%), next to the binary NAME_error.png")
