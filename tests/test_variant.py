"""train.variant: a checkpoint written as another variant of its widths (the start that
`--init_variant` trains from), and its refusals."""

import subprocess
import sys
from pathlib import Path

import numpy as np
from safetensors.numpy import load_file

from ps_jax import convert
from train.variant import main

ROOT = Path(__file__).resolve().parents[1]
BIG = ROOT / "train/init/ps_jax_tiny_wide_big_mean.safetensors"


def test_variant_drops_the_fusion_head_and_keeps_every_other_tensor(tmp_path, capsys):
    out = tmp_path / "nofusion.safetensors"
    assert main([str(BIG), "--preset", "tiny-wide-nofusion", "--out", str(out)]) == 0
    assert "dropped 3 tensors: conf_0/conv/kernel, conf_1/bias, conf_1/kernel; 0 fresh" in capsys.readouterr().out
    src, got = load_file(BIG), load_file(out)
    assert set(got) == {k for k in src if not k.startswith("conf.")} and len(got) == len(src) - 3
    assert all(np.array_equal(got[k], src[k]) for k in got)
    cfg = convert.stored_config(out)
    assert cfg.fusion == "none" and cfg.max_disp == convert.stored_config(BIG).max_disp == 160

    back = tmp_path / "aif.safetensors"  # the other way the head is a fresh init of its shapes
    assert main([str(out), "--preset", "tiny-wide", "--out", str(back), "--seed", "5"]) == 0
    again = load_file(back)
    assert set(again) == set(src) and convert.stored_config(back).fusion == "aif"
    assert all(again[k].shape == src[k].shape for k in src)
    assert all(np.array_equal(again[k], src[k]) for k in got)
    assert not np.array_equal(again["conf.0.conv.weight"], src["conf.0.conv.weight"])


def test_variant_refuses_another_width_and_its_own_input(tmp_path):
    out = tmp_path / "tiny.safetensors"
    r = subprocess.run([sys.executable, "-m", "train.variant", str(BIG), "--preset", "tiny", "--out", str(out)],
                       cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert r.stderr.startswith("train.variant: the checkpoint is another width, not only another variant: ")
    assert "desc_1/kernel: checkpoint (1, 1, 32, 16), variant (1, 1, 16, 8)" in r.stderr and not out.exists()
    assert main([str(BIG), "--preset", "tiny-wide-nofusion", "--out", str(BIG)]) == 2
    assert main([str(BIG), "--preset", "nope", "--out", str(out)]) == 2 and not out.exists()
