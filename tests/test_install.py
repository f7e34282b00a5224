"""The install that fits the job: a plain install runs the demo, and the inference
modules import without the training packages."""
import subprocess
import sys
import textwrap
import venv

import pytest

from conftest import ROOT, subprocess_env

TRAIN_ONLY = ("grain", "tensorboardX", "PIL", "torch")
# what a plain install must not pull (Pillow comes with scikit-image)
NOT_INSTALLED = ("grain", "tensorboardX", "torch")

_BLOCKED = textwrap.dedent("""
    import importlib.abc, pkgutil, sys
    BLOCK = set(sys.argv[1].split(","))
    class Block(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name.split(".")[0] in BLOCK:
                raise ImportError(f"{name} is training-only")
    sys.meta_path.insert(0, Block())
    import ps_jax
    names = [m.name for m in pkgutil.iter_modules(ps_jax.__path__)]
    for n in names:
        __import__("ps_jax." + n)
    print(len(names), "modules")
""")


@pytest.mark.slow  # a subprocess importing every module
def test_inference_modules_import_without_training_packages():
    r = subprocess.run([sys.executable, "-c", _BLOCKED, ",".join(TRAIN_ONLY)], cwd=ROOT.parent,
                       env=subprocess_env(), capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    assert int(r.stdout.split()[0]) >= 15


def _pip(py, *args, timeout=1800):
    return subprocess.run([str(py), "-m", "pip", *args], capture_output=True, text=True, timeout=timeout)


@pytest.mark.slow
@pytest.mark.heavy  # builds a virtualenv and installs the package with its dependencies (about 9 minutes)
def test_plain_install_runs_the_demo(tmp_path):
    env_dir = tmp_path / "venv"
    venv.EnvBuilder(with_pip=True).create(env_dir)
    py = env_dir / "bin" / "python"
    probe = _pip(py, "download", "--no-deps", "-q", "-d", str(tmp_path / "probe"), "jax>=0.10,<0.11", timeout=300)
    if probe.returncode != 0:
        pytest.skip("package registry unreachable (pip download jax failed): " + probe.stderr.strip()[-300:])
    r = _pip(py, "install", "-q", str(ROOT))
    assert r.returncode == 0, r.stderr[-3000:]
    # the inference install leaves the training packages out
    r = subprocess.run([str(py), "-c", "import importlib.util as u, sys; "
                        f"print([m for m in {list(NOT_INSTALLED)!r} if u.find_spec(m)])"],
                       capture_output=True, text=True, cwd=tmp_path)
    assert r.returncode == 0 and r.stdout.strip() == "[]", (r.stdout, r.stderr[-2000:])
    # from another folder, so the installed package runs, not the checkout
    r = subprocess.run([str(env_dir / "bin" / "ps-jax"), "demo", "--out", str(tmp_path / "demo")],
                       capture_output=True, text=True, cwd=tmp_path, timeout=1800)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "EPE" in r.stdout
    assert any((tmp_path / "demo").glob("*.pfm")) and any((tmp_path / "demo").glob("*.png"))
