"""Studies on a cluster (`--cluster`, `pantojax.studies.cluster`): a tiny grid on a local
Dask cluster of two worker processes writes the very files the plain run writes; the chunks
come back in the study's order from any executor; a failed chunk is one error line naming
it; no Dask, a bad spec or an unreachable scheduler is one `error:` line, exit 2.

The tests that start Dask are skipped where the optional `cluster` extra is not installed."""

import concurrent.futures as cf
import csv
import json
import operator
import socket
import sys
import time

import numpy as np
import pytest
from conftest import one_error

import pantojax as pj
from pantojax import studies as st
from pantojax.__main__ import main
from pantojax.studies import _cluster

try:
    import distributed

    HAVE_DASK = True
except ImportError:
    HAVE_DASK = False
needs_dask = pytest.mark.skipif(
    not HAVE_DASK, reason='needs the cluster extra: pip install "pantojax[cluster]"'
)

HEIGHT = 2.0
# test_studies.py's small grid (2 chunks of 3, the second padded): one compilation for both
GRID = dict(
    params={"head.B_hc": [0.0, 20.0]},
    frequencies=[1.0, 3.0],
    amplitudes=[0.01],
    duration=1.0,
    settle=0.5,
    chunk_size=3,
    hold_uplift=90.0,
)
GRID_ARGV = ["study", "grid", "--param", "head.B_hc=0,20", "--freq", "1,3", "--amplitude",
             "0.01", "--duration", "1", "--settle", "0.5", "--chunk-size", "3"]  # fmt: skip


@pytest.fixture(scope="module")
def model():
    return pj.load_config("bs129.yaml").model


@pytest.fixture(scope="module")
def plain(model):
    return st.run_grid(model, height=HEIGHT, **GRID)


def _same(a, b):
    assert a.names == b.names
    for k in a.names:
        assert a.columns[k].dtype == b.columns[k].dtype, k
        np.testing.assert_array_equal(a.columns[k], b.columns[k], err_msg=k, strict=True)


def _run(capsys, *argv):
    rc = main(list(argv))
    out, err = capsys.readouterr()
    return rc, out, err


class _LastFirst(cf.ThreadPoolExecutor):
    """Two threads; the first chunk waits a while, so the second comes back first."""

    def __init__(self):
        super().__init__(max_workers=2)
        self.n = 0

    def submit(self, fn, /, *args, **kwargs):
        self.n += 1
        delay = 1.0 if self.n == 1 else 0.0
        return super().submit(lambda: (time.sleep(delay), fn(*args, **kwargs))[1])


def test_chunks_from_an_executor_come_back_in_the_study_order(model, plain):
    done = []
    with _LastFirst() as ex:
        got = st.run_grid(model, height=HEIGHT, executor=ex, progress=lambda d, n: done.append(d),
                          **GRID)  # fmt: skip
    _same(got, plain)
    assert done == [1, 2]
    assert got.settings["executor"]["workers_used"] == 1  # this process, two threads
    assert "executor" not in plain.settings


class _Failing(cf.ThreadPoolExecutor):
    """Runs the first chunk; the second raises, as a task raising on a worker would."""

    def __init__(self):
        super().__init__(max_workers=1)
        self.n = 0

    def submit(self, fn, /, *args, **kwargs):
        self.n += 1
        if self.n == 2:
            return super().submit(operator.truediv, 1.0, 0)
        return super().submit(fn, *args, **kwargs)


def test_a_failed_chunk_is_named(model, plain):
    with _Failing() as ex, pytest.raises(st.ChunkError) as e:
        st.run_grid(model, height=HEIGHT, executor=ex, **GRID)
    # chunks run sorted by (frequency, amplitude): chunk 2 holds the 3 Hz points
    assert "chunk 2 of 2 (3 points, 3-3 Hz) failed on the cluster: ZeroDivisionError" in str(
        e.value
    )


def test_cli_failed_chunk_is_one_error_line(plain, capsys, monkeypatch):
    import contextlib

    @contextlib.contextmanager
    def fake(spec, timeout, where):
        with _Failing() as ex:
            ex.spec, ex.describe = spec, lambda: spec
            yield ex

    monkeypatch.setattr(st, "cluster", fake)
    rc, out, err = _run(capsys, *GRID_ARGV, "--cluster", "local:2")
    assert rc == 1
    assert "chunk 2 of 2" in one_error(err) and "ZeroDivisionError" in err


@pytest.mark.parametrize(
    "spec, want",
    [
        ("local", ("local", None)),
        ("local:3", ("local", 3)),
        ("tcp://10.0.0.5:8786", ("tcp://10.0.0.5:8786", None)),
        ("sched.example.org:8786", ("tcp://sched.example.org:8786", None)),
        ("tls://[::1]:8786", ("tls://[::1]:8786", None)),
    ],
)
def test_cluster_specs(spec, want):
    assert _cluster.parse_spec(spec) == want


@pytest.mark.parametrize(
    "argv, where, what",
    [
        (["--cluster", "local:0"], "--cluster", "local:N needs a whole number"),
        (["--cluster", "local:two"], "--cluster", "local:N needs a whole number"),
        (["--cluster", "my cluster"], "--cluster", "expected local, local:N or a scheduler"),
        # refused before any connection: Dask's half-built Client printed a traceback
        (["--cluster", "bogus://x"], "--cluster", "expected local, local:N or a scheduler"),
        (["--cluster", "tcp://127.0.0.1"], "--cluster", "expected local, local:N or a scheduler"),
        (["--cluster", "local", "--cluster-timeout", "0"], "--cluster-timeout", "> 0"),
    ],
)
def test_cli_bad_cluster_options(capsys, argv, where, what):
    rc, _, err = _run(capsys, "study", "grid", "--freq", "1", *argv)
    line = one_error(err)
    assert rc == 2 and line.startswith(f"error: {where}: ") and what in line, line


def test_cli_without_dask_says_what_to_install(capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed -> ImportError
    rc, _, err = _run(capsys, "study", "scale", "--n", "1", "--cluster", "local:2")
    line = one_error(err)
    assert rc == 2 and line.startswith("error: --cluster: ")
    assert 'pip install "pantojax[cluster]"' in line


@needs_dask
def test_cli_unreachable_scheduler_times_out(capsys):
    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    t0 = time.perf_counter()
    rc, _, err = _run(capsys, *GRID_ARGV, "--cluster", f"tcp://127.0.0.1:{port}",
                      "--cluster-timeout", "1")  # fmt: skip
    line = one_error(err)
    assert rc == 2 and f"tcp://127.0.0.1:{port}: no Dask scheduler answered within 1 s" in line
    assert time.perf_counter() - t0 < 30


def _table(path):
    with open(path) as fh:
        rows = list(csv.reader(fh))
    return rows[0], np.array(rows[1:], dtype=float)


@pytest.mark.slow  # two workers start and compile: ~36 s (CI's slow step runs it)
@needs_dask
def test_cli_grid_on_a_local_cluster_writes_the_same_files(plain, capsys, tmp_path):
    rc, _, err = _run(capsys, *GRID_ARGV, "--out", str(tmp_path / "one"))
    assert rc == 0
    rc, _, err = _run(capsys, *GRID_ARGV, "--out", str(tmp_path / "two"), "--cluster", "local:2")
    assert rc == 0, err
    assert "cluster: local:2 (2 workers)" in err
    # the table, bit for bit (floats written with repr), and the same arrays as the library's
    one, two = (tmp_path / d / "grid.csv" for d in ("one", "two"))
    assert one.read_bytes() == two.read_bytes()
    head, table = _table(two)
    for i, k in enumerate(head):
        want = plain.columns[k].astype(float)
        np.testing.assert_array_equal(table[:, i], want, err_msg=k)
    docs = [json.loads((tmp_path / d / "grid.json").read_text()) for d in ("one", "two")]
    assert docs[0]["rows"] == docs[1]["rows"]
    ran = docs[1]["settings"]["executor"]
    # both workers took a chunk, and each traced (compiled) the chunk function once
    assert ran == {"on": "local:2", "workers_used": 2, "chunk_traces_max": 1}


@needs_dask
@pytest.mark.slow
def test_a_task_raising_on_a_dask_worker_is_named(model):
    class Failing:
        def __init__(self, ex):
            self.ex, self.n, self.spec = ex, 0, ex.spec

        def submit(self, fn, *args):
            self.n += 1
            return (
                self.ex.submit(operator.truediv, 1.0, 0)
                if self.n == 1
                else self.ex.submit(fn, *args)
            )

    with st.cluster("local:1") as ex, pytest.raises(st.ChunkError) as e:
        st.run_grid(model, height=HEIGHT, executor=Failing(ex), **GRID)
    assert "chunk 1 of 2" in str(e.value) and "ZeroDivisionError" in str(e.value)


@needs_dask
@pytest.mark.slow
def test_cli_grid_on_a_running_scheduler_by_address(plain, capsys, tmp_path):
    import logging

    with distributed.LocalCluster(n_workers=0, dashboard_address=None,
                                  silence_logs=logging.ERROR) as lc:  # fmt: skip
        addr = lc.scheduler_address
        rc, _, err = _run(capsys, *GRID_ARGV, "--cluster", addr, "--cluster-timeout", "2")
        assert rc == 2 and "the scheduler has no worker after 2 s" in one_error(err)
        lc.scale(1)
        rc, _, err = _run(capsys, *GRID_ARGV, "--out", str(tmp_path / "a"), "--cluster", addr,
                          "--cluster-timeout", "60")  # fmt: skip
    assert rc == 0, err
    head, table = _table(tmp_path / "a" / "grid.csv")
    for i, k in enumerate(head):
        np.testing.assert_array_equal(table[:, i], plain.columns[k].astype(float), err_msg=k)
