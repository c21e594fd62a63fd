"""The command-line process: the catch-all exit of `guarded`, and the persistent compilation
cache that `python -m fit` / `python -m pantojax` set up for their own process."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from pantojax.cli import guarded

ROOT = Path(__file__).resolve().parents[1]


def _boom():
    raise ZeroDivisionError("float division by zero\nsecond line")


def test_a_defect_ends_in_one_error_line_not_a_traceback(capsys, monkeypatch):
    monkeypatch.delenv("PANTOJAX_TRACEBACK", raising=False)
    assert guarded(_boom) == 1
    out, err = capsys.readouterr()
    assert out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1
    assert lines[0].startswith("error: internal error: ZeroDivisionError: float division by zero")
    assert "Traceback" not in err and "PANTOJAX_TRACEBACK=1" in err


def test_the_traceback_on_request(monkeypatch):
    monkeypatch.setenv("PANTOJAX_TRACEBACK", "1")
    with pytest.raises(ZeroDivisionError, match="float division"):
        guarded(_boom)


def test_bad_input_keeps_status_2(capsys):
    from pantojax import InputError

    def bad():
        raise InputError("must be > 0, got -1", where="run.yaml: duration")

    assert guarded(bad) == 2
    assert capsys.readouterr().err.startswith("error: run.yaml: duration")


def _cache_env(cache, **extra):
    env = dict(os.environ, PANTOJAX_COMPILATION_CACHE=str(cache), **extra)
    for k in ("JAX_COMPILATION_CACHE_DIR", "EQX_ON_ERROR",
              "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "JAX_COMPILATION_CACHE_MAX_SIZE"):
        if k not in extra:
            env.pop(k, None)
    return env


_TINY = """
import jax, jax.numpy as jnp
from pantojax._runtime import command_runtime
command_runtime()
print(float(jax.jit(lambda x: jnp.sin(x) * 3.0 + 1.0)(jnp.float32(0.5))))
print(jax.config.jax_persistent_cache_min_compile_time_secs)
"""


def test_a_program_that_compiles_fast_is_cached_whole(tmp_path):
    """The commands keep every compiled program (JAX's threshold is 1 s; most of theirs
    compile in less), each entry written to a temporary file and renamed into place, so a
    thread or process reading the folder never finds half an entry; a second process reads
    it back. A user's own threshold is left alone."""
    cache = tmp_path / "xla"

    def run(env):
        p = subprocess.run([sys.executable, "-c", _TINY], cwd=ROOT, env=env,
                           capture_output=True, text=True, timeout=120)
        assert p.returncode == 0, p.stderr
        return p.stdout.split()

    out = run(_cache_env(cache))
    assert out[1] == "0.0"
    entries = sorted(p.name for p in cache.iterdir())
    assert entries and all(n.endswith("-cache") for n in entries)  # no temporary left over
    assert run(_cache_env(cache)) == out
    assert sorted(p.name for p in cache.iterdir()) == entries  # read back, none new
    # the user's own threshold: JAX's cache as it is, the fast program not written
    other = tmp_path / "other"
    out = run(_cache_env(other, JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="30"))
    assert out[1] == "30.0"
    assert not [p for p in other.iterdir() if p.name.endswith("-cache")]


def _simulate(tmp_path, cache, name):
    # the command keeps every program, however fast it compiled (JAX's own threshold is
    # 1 s, and on an idle machine this short solve was sometimes not written): what is
    # tested is that the solve can be cached at all (no host callback in it)
    env = _cache_env(cache)
    out = tmp_path / f"{name}.csv"
    cmd = [sys.executable, "-m", "pantojax", "simulate", "--config", "bs129.yaml", "--freq",
           "6", "--amplitude", "0.005", "--duration", "0.5", "--sample-rate", "200", "--out",
           str(out), "--json"]  # fmt: skip
    p = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout), out.read_text()


def test_a_second_run_reads_the_compiled_solve_from_the_cache(tmp_path):
    cache = tmp_path / "xla"
    doc1, csv1 = _simulate(tmp_path, cache, "a")
    entries = sorted(p.name for p in cache.iterdir())
    assert entries, "the first run cached nothing (the solve holds a host callback?)"
    doc2, csv2 = _simulate(tmp_path, cache, "b")
    assert sorted(p.name for p in cache.iterdir()) == entries  # every program found, none new

    def rows(text):
        return [line for line in text.splitlines() if not line.startswith("#")]

    assert rows(csv1) == rows(csv2)  # the cached program computes the same run, bit for bit
    assert doc1["num_steps"] == doc2["num_steps"]


def test_the_cache_folder_and_turning_it_off(monkeypatch):
    from pantojax import _runtime

    monkeypatch.setenv(_runtime.ENV_CACHE, "off")
    assert _runtime.cache_dir() is None
    monkeypatch.setenv(_runtime.ENV_CACHE, "~/somewhere")
    assert _runtime.cache_dir() == os.path.expanduser("~/somewhere")
    monkeypatch.delenv(_runtime.ENV_CACHE)
    monkeypatch.setenv("XDG_CACHE_HOME", "/var/tmp/c")
    assert _runtime.cache_dir() == os.path.join("/var/tmp/c", "pantojax", "xla")
