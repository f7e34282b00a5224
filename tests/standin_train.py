"""train.py's outward behaviour without a model, for the timed-run tests.

    python tests/standin_train.py --config NAME [--field value ...]

The command line is parsed by train.py's own ``parse_args``; then, as train.py does, it
logs one metrics.jsonl row per step (``loss``, ``steps_per_s`` measured from the first
step), saves ``<ckpt_dir>/<step>`` at ``stop_step``, on SIGTERM (then exits 75) and at the
end, and writes the export after the last step. $STANDIN_TRAIN holds the JSON timing:
``startup`` (s before the first step), ``rate`` (steps/s), ``main_rate`` (steps/s of a run
with no stop_step, default ``rate``).
"""
import json
import os
import signal
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from train.train import parse_args  # noqa: E402


def main(argv):
    tc = parse_args(argv)
    spec = json.loads(os.environ.get("STANDIN_TRAIN", "{}"))
    rate = spec.get("rate", 10.0) if tc.stop_step is not None else spec.get("main_rate", spec.get("rate", 10.0))
    ck, log = Path(tc.ckpt_dir), Path(tc.log_dir)
    step, stop = 0, []

    def save():
        (ck / str(step)).mkdir(parents=True, exist_ok=True)

    signal.signal(signal.SIGTERM, lambda *a: stop.append(1))
    time.sleep(spec.get("startup", 1.0))
    log.mkdir(parents=True, exist_ok=True)
    end = tc.total_steps if tc.stop_step is None else min(tc.stop_step, tc.total_steps)
    first = None
    with open(log / "metrics.jsonl", "a") as f:
        while step < end and not stop:
            time.sleep(1.0 / rate)
            step += 1
            first = first or (step, time.time())
            done = step - first[0]
            f.write(json.dumps({"step": step, "loss": 1.0 / step,
                                "steps_per_s": done / (time.time() - first[1]) if done else 0.0}) + "\n")
            f.flush()
    save()
    if stop:
        return 75
    if step == tc.total_steps and tc.export:
        Path(tc.export).parent.mkdir(parents=True, exist_ok=True)
        Path(tc.export).write_bytes(b"weights after %d steps" % step)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
