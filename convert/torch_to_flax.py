"""Convert PromptStereo checkpoints between the original PyTorch layout and Flax.

    # official PromptStereo weights -> orbax directory (params + config.json)
    python convert/torch_to_flax.py PromptStereo.safetensors out/promptstereo_vitl
    # the '576' checkpoints: the range is not in the weights
    python convert/torch_to_flax.py PromptStereo-576.safetensors out/ps576 --max-disp 576
    # a Depth Anything V2 checkpoint -> the original training's initial PromptStereo
    python convert/torch_to_flax.py depth_anything_v2_vitl.pth out/init_vitl --seed 0
    # back: a converted directory (or any checkpoint) -> the original torch layout
    python convert/torch_to_flax.py out/promptstereo_vitl exported.safetensors

Importable: `convert(src, dst, preset=None, max_disp=None, seed=0)`.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ps_jax import convert as cv
from ps_jax.torch_layout import CheckpointError

TORCH_SUFFIXES = (".safetensors", ".pth", ".pt")


def convert(src, dst, preset=None, max_disp=None, seed=0):
    """src (torch file or converted dir) -> dst (a directory, or a torch file by suffix).

    dst appears complete or not at all; an existing dst file (or non-empty folder) is
    refused before any work, so no output ever replaces an input.
    """
    dst = Path(dst)
    if dst.exists() and (not dst.is_dir() or any(dst.iterdir())):
        raise FileExistsError(f"output exists: {dst} (remove it or choose another name)")
    params, cfg, kind = cv.load_params(src, preset, max_disp, seed)
    if dst.suffix in TORCH_SUFFIXES:
        cv.save_torch(dst, params)
    else:
        cv.save_orbax(dst, params, cfg)
    return cfg, kind


def main(argv=None):
    ap = argparse.ArgumentParser(description="Convert PromptStereo checkpoints (torch <-> Flax/orbax).")
    ap.add_argument("src", help="a .safetensors/.pth (PromptStereo or Depth Anything V2) or a converted directory")
    ap.add_argument("dst", help="an output directory (orbax), or a .safetensors/.pth file (original layout)")
    ap.add_argument("--preset", help="config preset when the shapes cannot tell (custom widths)")
    ap.add_argument("--max-disp", type=int, help="cost-volume range: 192 (default) or 576")
    ap.add_argument("--seed", type=int, default=0, help="init seed of the non-DAv2 parts (DAv2 input)")
    args = ap.parse_args(argv)
    try:
        cfg, kind = convert(args.src, args.dst, args.preset, args.max_disp, args.seed)
    except (CheckpointError, OSError, ValueError, ImportError) as e:  # OSError: missing, existing, unwritable
        msg = " ".join(str(e).split())  # one line
        if isinstance(e, CheckpointError) and Path(args.src).name not in msg:
            msg = f"{args.src}: {msg}"
        print(f"torch_to_flax: error: {msg}", file=sys.stderr)
        return 2
    print(f"{kind} {args.src} -> {args.dst} (embed {cfg.vit.embed_dim}, features {cfg.features}, "
          f"max_disp {cfg.max_disp})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
