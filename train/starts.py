"""The command shape `python -m train.variant` and `python -m train.widen` share: a
checkpoint in, a run's start out, as a .safetensors checkpoint of another preset (the
input's max_disp), the weights to average that run with (`python -m train.average`).
Exit status: 0 written; 2 a bad command line or a checkpoint that cannot become the
preset (one line, prefixed with the command's name)."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Callable, Optional, Sequence, Tuple


def write_start(argv: Optional[Sequence[str]], prog: str, description: str,
                make: Callable[[dict, object, object, int], Tuple[dict, str]],
                preset_help: str, seed_help: str) -> int:
    """Parse ``CKPT --preset P --out OUT.safetensors [--seed S]``, load CKPT with its stored
    config, and write ``make(params, its config, P's config, seed) -> (params, note)``;
    ``note`` ends the line printed on success. ``make`` raises ValueError to refuse."""
    from ps_jax import convert, get_config

    name = prog.split()[-1]
    ap = argparse.ArgumentParser(prog=prog, description=description)
    ap.add_argument("checkpoint", type=Path, help="a PromptStereo checkpoint (.safetensors / .pth / orbax folder)")
    ap.add_argument("--preset", required=True, help=preset_help)
    ap.add_argument("--out", type=Path, required=True, help="a .safetensors file name (written with its config)")
    ap.add_argument("--seed", type=int, default=0, help=seed_help)
    a = ap.parse_args(argv)
    try:
        if a.out.suffix != ".safetensors":
            raise ValueError(f"--out {a.out}: expected a .safetensors file name")
        if a.out.resolve() == a.checkpoint.resolve():
            raise ValueError(f"--out {a.out} is the input; a run's start never replaces its checkpoint")
        preset = get_config(a.preset)
        params, src_cfg, kind = convert.load_params(a.checkpoint, seed=a.seed)
        if kind == "dav2":
            raise ValueError(f"{a.checkpoint}: a Depth Anything V2 checkpoint; its stereo half is not trained weights")
        want = preset.replace(max_disp=src_cfg.max_disp)
        params, note = make(params, src_cfg, want, a.seed)
    except (ValueError, OSError) as e:  # CheckpointError and an unknown preset are ValueErrors
        print(f"{name}: {e}", file=sys.stderr)
        return 2
    convert.save_torch(a.out, params, cfg=want)
    print(f"wrote {a.out}: {a.preset}; {note}")
    return 0
