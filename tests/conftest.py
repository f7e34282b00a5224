"""Shared fixtures: the reference folder (``../shared/reference`` beside the repo root,
or ``$PS_JAX_REFERENCE``), the tiny golden cases, one cached forward per case, the
``heavy`` and ``slow`` tiers."""
from __future__ import annotations

import contextlib
import functools
import os
from pathlib import Path

import jax
import numpy as np
import pytest

# Tests do not write to the user's compilation cache (the cache tests set their own).
os.environ.setdefault("PS_JAX_COMPILATION_CACHE", "0")

# Parity is asserted in full float32 (GPU matmuls would otherwise use TF32).
jax.config.update("jax_default_matmul_precision", "highest")

ROOT = Path(__file__).resolve().parents[1]
REF = Path(os.environ["PS_JAX_REFERENCE"]).expanduser().resolve() if os.environ.get("PS_JAX_REFERENCE") \
    else ROOT.parent / "shared" / "reference"
TINY = REF / "tiny"
# Under CI a missing reference fails every parity test instead of skipping it.
IN_CI = os.environ.get("CI", "").strip().lower() not in ("", "0", "false", "no")
# Tests that use these fixtures compile the model (tens of seconds each on a CPU).
SLOW_FIXTURES = {"tiny_forward", "tiny_params", "tiny_ckpt"}


def pytest_addoption(parser):
    parser.addoption("--run-heavy", action="store_true", default=False,
                     help="also run the heavy cases: full-size ViT-L, the fresh-virtualenv install, the 8-device step")


# The files that take longest (compiles, subprocesses), longest first: with the README's
# ``-n auto`` (pytest-xdist, whole files per worker, in this order) the long ones start
# first and the short ones fill in behind them. Only the order changes, never what runs.
LONGEST_FIRST = ("test_train_step.py", "test_recurrent.py", "test_train_guard.py", "test_refine_grad.py",
                 "test_train_mode.py", "test_compile_cache.py", "test_model.py", "test_cli.py", "test_export.py",
                 "test_bench.py", "test_bf16.py", "test_api.py", "test_cli_failures.py")


def _file_rank(item) -> int:
    name = item.path.name
    return LONGEST_FIRST.index(name) if name in LONGEST_FIRST else len(LONGEST_FIRST)


def pytest_collection_modifyitems(config, items):
    items.sort(key=_file_rank)  # stable: each file's tests keep their order
    for item in items:
        if SLOW_FIXTURES & set(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.slow)
    if config.getoption("--run-heavy"):
        return
    skip = pytest.mark.skip(reason="heavy case: run with --run-heavy")
    for item in items:
        if "heavy" in item.keywords:
            item.add_marker(skip)


def require_ref(path: Path = TINY) -> Path:
    """``path`` (a folder or file of the reference) or skip; under CI (``CI=true``) fail."""
    if not path.exists():
        msg = (f"reference not found: {path} (the golden fixtures live in ../shared/reference beside "
               f"the repository root; set PS_JAX_REFERENCE to the folder holding tiny/ to use another place)")
        if IN_CI:
            pytest.fail(msg + "; CI requires it", pytrace=False)
        pytest.skip(msg)
    return path


# Behavioural tests (a loss goes down, variants differ, a resume is bitwise, autodiff
# matches finite differences) compile with LLVM at -O0: the same HLO, about half the
# compile time. Parity tests against the original keep XLA's defaults, what users run.
FAST_COMPILE = {"xla_backend_optimization_level": 0}


def fast_jit(fun, **kw):
    """``jax.jit`` with ``FAST_COMPILE``: for the behavioural tests only."""
    return jax.jit(fun, compiler_options=FAST_COMPILE, **kw)


def subprocess_env(fast_compile: bool = False, **extra) -> dict:
    """The environment for a child Python: this checkout's packages first; with
    ``fast_compile`` its XLA compiles as ``FAST_COMPILE`` (behavioural runs only)."""
    path = os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH", "")) if p)
    env = dict(os.environ, PYTHONPATH=path, **extra)
    if fast_compile:
        flags = " ".join(f"--{k}={v}" for k, v in FAST_COMPILE.items())
        env["XLA_FLAGS"] = " ".join(f for f in (env.get("XLA_FLAGS", ""), flags) if f)
    return env


@pytest.fixture(scope="session")
def tiny_dir():
    return require_ref()


@functools.lru_cache(maxsize=None)
def _golden(name):
    return dict(np.load(TINY / f"{name}.npz"))


@pytest.fixture(scope="session")
def golden():
    require_ref()
    return _golden


@functools.lru_cache(maxsize=None)
def _tiny_params():
    from ps_jax import convert
    state = convert.read_state_dict(TINY / "promptstereo_tiny.safetensors")
    cfg = convert.infer_config(state)
    return convert.params_from_state_dict(state, cfg), cfg


@pytest.fixture(scope="session")
def tiny_params():
    require_ref()
    return _tiny_params()


@contextlib.contextmanager
def count_compiles():
    """Yields a list that collects one entry per XLA backend compile inside the block."""
    seen = []

    def listener(name, _duration, **_kw):
        if "backend_compile" in name:
            seen.append(name)

    jax.monitoring.register_event_duration_secs_listener(listener)
    try:
        yield seen
    finally:
        jax.monitoring.unregister_event_duration_listener(listener)


def nhwc(x):
    """NCHW / NCDHW golden -> NHWC / NDHWC."""
    x = np.asarray(x)
    if x.ndim == 4:
        return x.transpose(0, 2, 3, 1)
    if x.ndim == 5:
        return x.transpose(0, 2, 3, 4, 1)
    return x


def rel_err(ours, ref):
    """max-abs error / max-abs of the reference."""
    ours = np.asarray(ours, np.float64)
    ref = np.asarray(ref, np.float64)
    assert ours.shape == ref.shape, f"shape {ours.shape} vs reference {ref.shape}"
    return float(np.abs(ours - ref).max() / max(np.abs(ref).max(), 1e-30))


@functools.lru_cache(maxsize=None)
def _forward(case):
    import jax.numpy as jnp
    from ps_jax.model import forward
    params, cfg = _tiny_params()
    z = _golden(case)
    left, right = jnp.asarray(nhwc(z["left"])), jnp.asarray(nhwc(z["right"]))
    fn = jax.jit(lambda p, l, r: forward(p, cfg, l, r, 32, intermediates=True))
    return jax.tree_util.tree_map(np.asarray, fn(params, left, right))


@pytest.fixture(scope="session")
def tiny_forward():
    require_ref()
    return _forward


CASES = ["case_64x128_b1", "case_96x160_b2"]
