"""bench/start_up.py: one process fills the caches, the next reads them."""
import json
import subprocess
import sys

import pytest

from conftest import ROOT, TINY, require_ref, subprocess_env


@pytest.mark.slow  # two child processes, the first compiles the tiny model at 64x128
def test_second_process_row_reads_the_caches():
    ckpt = require_ref(TINY / "promptstereo_tiny.safetensors")
    r = subprocess.run([sys.executable, str(ROOT / "bench" / "start_up.py"), "--checkpoint", str(ckpt),
                        "--size", "64", "128", "--iters", "1", "--runs", "1"],
                       capture_output=True, text=True, timeout=600, cwd=ROOT, env=subprocess_env())
    assert r.returncode == 0, r.stderr[-2000:]
    first, second = [json.loads(line) for line in r.stdout.strip().splitlines()]
    assert first["process"] == "fills the caches" and second["process"] == "second 1"
    assert first["cache_misses"] >= 1 and first["flax_imported"] is True
    assert second["cache_hits"] >= 1 and second["cache_misses"] == 0 and second["flax_imported"] is False
    for row in (first, second):
        parts = row["import_s"] + row["load_s"] + row["first_predict_s"]
        assert row["to_first_disparity_s"] == pytest.approx(parts, abs=0.01)
    assert second["to_first_disparity_s"] < first["to_first_disparity_s"]  # loading beats compiling
    if "ynn_fusion" not in subprocess_env().get("XLA_FLAGS", ""):  # the tiny model's own choice
        assert first["xla_options"] == second["xla_options"] == {"xla_cpu_experimental_ynn_fusion_type": ""}
