"""The persistent compilation cache: on by default in the user cache folder, hit by a
second process, off with PS_JAX_COMPILATION_CACHE=0, never over a user's own setting;
the trace cache beside it (`ps_jax.trace_cache`): a second process traces nothing."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import pytest

from ps_jax import compile_cache, trace_cache

from conftest import ROOT, TINY, require_ref

# One process: load the tiny fixture with load_model's defaults, predict once at
# 64x128, report jax's cache events, the predict seconds and the cache settings.
SCRIPT = r"""
import json, sys, time
import jax, numpy as np
events = {}
def count(name, **kw):
    events[name] = events.get(name, 0) + 1
jax.monitoring.register_event_listener(count)
import ps_jax
traces = dict(forward=0, init=0)  # the model traced for predict, the Flax init traced for the shapes
if sys.argv[2] == "count":  # importing the model here would hide whether ps_jax needed it
    from ps_jax import model as model_lib
    def counting(fn, name):
        def wrapped(*a, **k):
            traces[name] += 1
            return fn(*a, **k)
        return wrapped
    model_lib.forward = counting(model_lib.forward, "forward")
    model_lib.trace_init = counting(model_lib.trace_init, "init")
model = ps_jax.load_model(sys.argv[1])
left = np.random.default_rng(0).uniform(0, 255, (64, 128, 3)).astype(np.float32)
t = time.perf_counter()
disp = model.predict(left, np.roll(left, -3, axis=1), iters=1)
seconds = time.perf_counter() - t
print(json.dumps(dict(seconds=seconds, hits=events.get("/jax/compilation_cache/cache_hits", 0),
                      misses=events.get("/jax/compilation_cache/cache_misses", 0),
                      cache_dir=jax.config.jax_compilation_cache_dir,
                      max_size=jax.config.jax_compilation_cache_max_size,
                      disp_sum=float(np.float64(disp).sum()), traces=traces,
                      imported=sorted(m for m in ("flax", "ps_jax.model") if m in sys.modules))))
"""


def _env(tmp_path, switch):
    env = dict(os.environ, XDG_CACHE_HOME=str(tmp_path / "xdg"), PYTHONPATH=str(ROOT),
               PS_JAX_COMPILATION_CACHE=switch)
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    return env


def _start(tmp_path, switch, count=True):
    return subprocess.Popen([sys.executable, "-c", SCRIPT, str(TINY / "promptstereo_tiny.safetensors"),
                             "count" if count else "modules"],
                            cwd=ROOT, env=_env(tmp_path, switch), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def _finish(proc):
    out, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err[-2000:]
    assert "persistent compilation cache" not in err.lower(), err[-2000:]  # no read/write errors
    return json.loads(out.strip().splitlines()[-1])


def _entries(d: Path):
    return sorted(p.name for p in d.glob("*-cache")) if d.is_dir() else []


def test_second_process_hits_the_cache(tmp_path):
    require_ref()
    cache = tmp_path / "xdg" / "ps-jax" / "xla"
    # two processes compile the same program at once into one fresh folder
    first = [_finish(p) for p in [_start(tmp_path, "1"), _start(tmp_path, "1")]]
    entries = _entries(cache)
    assert entries, "nothing was written to the cache folder"
    for r in first:
        assert r["cache_dir"] == str(cache)
        assert r["max_size"] == compile_cache.MAX_BYTES  # a size bound: jax locks reads and writes
    traces = tmp_path / "xdg" / "ps-jax" / "traces"
    written = {p.name: p.read_bytes() for p in traces.iterdir()}
    assert sorted(n.split("-")[0] for n in written) == ["predict", "shapes"], written.keys()
    assert all(r["traces"]["forward"] >= 1 and r["traces"]["init"] >= 1 for r in first), first
    second = _finish(_start(tmp_path, "1", count=False))
    assert second["hits"] >= 1 and second["misses"] == 0, second
    # shapes and program read back: the model code (and Flax) is never even imported
    assert second["imported"] == [], second
    assert _entries(cache) == entries  # nothing new compiled, nothing rewritten
    assert {p.name: p.read_bytes() for p in traces.iterdir()} == written
    assert second["disp_sum"] == first[0]["disp_sum"] == first[1]["disp_sum"]
    # loading the executable beats compiling it (several seconds for the tiny model)
    assert second["seconds"] < min(r["seconds"] for r in first), (second, first)
    # the exported program computes what the plain jitted predict computes, bit for bit
    plain = _finish(_start(tmp_path / "off", "0"))
    assert plain["disp_sum"] == second["disp_sum"] and plain["traces"]["forward"] == 1
    # a garbled entry is traced again and rewritten whole
    for name in written:
        (traces / name).write_bytes(b"\x00garbled")
    third = _finish(_start(tmp_path, "1"))
    assert third["traces"] == {"forward": 1, "init": 1} and third["disp_sum"] == second["disp_sum"], third
    assert {p.name: p.read_bytes() for p in traces.iterdir()} == written


def test_off_switch_writes_nothing(tmp_path):
    require_ref()
    r = _finish(_start(tmp_path, "0"))
    assert r["cache_dir"] is None and r["hits"] == 0 and r["misses"] == 0
    assert not (tmp_path / "xdg").exists()  # no compilation cache and no trace cache


def test_default_folder_and_switch():
    assert compile_cache.default_cache_dir({"XDG_CACHE_HOME": "/c"}) == Path("/c/ps-jax/xla")
    assert compile_cache.default_cache_dir({}) == Path.home() / ".cache" / "ps-jax" / "xla"
    assert compile_cache.enabled_by_env({}) is True
    assert compile_cache.enabled_by_env({compile_cache.ENV: "0"}) is False
    assert compile_cache.enabled_by_env({compile_cache.ENV: "off"}) is False
    with pytest.raises(ValueError, match="PS_JAX_COMPILATION_CACHE"):
        compile_cache.enabled_by_env({compile_cache.ENV: "maybe"})


def test_user_setting_wins(tmp_path, monkeypatch):
    """A folder the user configured is kept, with its size limit, and ours is not made."""
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert jax.config.jax_compilation_cache_dir is None
    jax.config.update("jax_compilation_cache_dir", str(tmp_path / "mine"))
    try:
        assert compile_cache.enable_compilation_cache(True) == tmp_path / "mine"
        assert jax.config.jax_compilation_cache_dir == str(tmp_path / "mine")
        assert jax.config.jax_compilation_cache_max_size == -1
        assert trace_cache.folder() is None  # no trace cache beside a folder ps-jax does not own
    finally:
        jax.config.update("jax_compilation_cache_dir", None)
    assert not (tmp_path / "xdg").exists()
    assert compile_cache.enable_compilation_cache(False) is None
    assert jax.config.jax_compilation_cache_dir is None


@pytest.mark.parametrize("bad", [b"\x00garbled", b"[]", b'{"a": 1}',
                                 b'{"a/b": [[1], "float32"], "a": [[1], "float32"]}'])
def test_a_shapes_entry_of_another_shape_is_traced_again(tmp_path, monkeypatch, bad):
    """Valid JSON that is not a shapes map (a list, a bare number, a leaf that is also a
    node) counts as garbled: the shapes are traced again and the entry rewritten."""
    from ps_jax import get_config

    monkeypatch.setattr(trace_cache, "folder", lambda: tmp_path)
    cfg = get_config("tiny")
    good = trace_cache.param_shapes(cfg)
    (entry,) = tmp_path.glob("shapes-*.json")
    written = entry.read_bytes()
    entry.write_bytes(bad)
    again = trace_cache.param_shapes(cfg)
    assert jax.tree_util.tree_structure(again) == jax.tree_util.tree_structure(good)
    assert jax.tree_util.tree_leaves(again) == jax.tree_util.tree_leaves(good)
    assert entry.read_bytes() == written
