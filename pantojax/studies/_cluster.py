"""A study's chunks on a Dask cluster (the optional `cluster` extra: `dask[distributed]`).

`cluster(spec)` opens one and yields an executor (a `concurrent.futures.Executor`):

    "local", "local:N"   N worker processes on this machine (default: one per usable core),
                         one thread each, started here and closed on leaving the block
    "tcp://host:port"    a running Dask scheduler (any Dask address; "host:port" means tcp)

`run_points(..., executor=...)` (and `run_study`, `run_grid`, `scale_study`, which pass it
on) then submits each chunk as one task (`map_chunks`): the chunk's points, the model and its
effects go as numpy arrays, the metrics come back as numpy arrays, and they are put back in
the study's order, so the result is the one the single-process run gives, bit for bit (the
worker runs the same compiled program: `_points.solve_chunk`, jax's x64, and the caller's
Equinox error mode and compilation-cache choice). A worker process compiles the chunk once
and reuses it for every later chunk of the same shape, as one process does. Any
`concurrent.futures.Executor` whose worker processes import pantojax will do as well.

The workers need the same pantojax, jax and jaxlib (bit-identical results also need the same
kind of CPU). Not here: Ray (a Dask scheduler only).
"""

import concurrent.futures as cf
import contextlib
import logging
import math
import os
import re
import socket
from collections.abc import Iterator

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._errors import InputError
from .._runtime import usable_cores

INSTALL = 'pip install "pantojax[cluster]" (that is, pip install "dask[distributed]")'
DEFAULT_TIMEOUT_S = 10.0


class ChunkError(RuntimeError):
    """A chunk's task raised on the cluster (or its worker died); the message names the
    chunk, its points and the worker's error."""


class ClusterExecutor(cf.Executor):
    """A Dask client as a `concurrent.futures` executor (`cluster` yields one).

    Attributes:
        spec: what it was opened with ("local:2", "tcp://host:8786").
        client: the `distributed.Client`.
    """

    def __init__(self, client, spec: str):
        self.spec = spec
        self.client = client
        self._ex = client.get_executor(pure=False)

    def submit(self, fn, /, *args, **kwargs):
        return self._ex.submit(fn, *args, **kwargs)

    def shutdown(self, wait=True, *, cancel_futures=False):
        self._ex.shutdown(wait=wait and not cancel_futures)

    def workers(self) -> int:
        """Worker processes the scheduler knows now."""
        return len(self.client.scheduler_info().get("workers", {}))

    def describe(self) -> str:
        n = self.workers()
        return f"{self.spec} ({n} worker{'s' if n != 1 else ''})"


def parse_spec(spec: str, *, where: str = "cluster") -> tuple[str, int | None]:
    """("local", workers or None) or (address, None); bad text is an InputError."""
    text = str(spec).strip()
    m = re.fullmatch(r"local(?::(.*))?", text)
    if m:
        if m.group(1) is None:
            return "local", None
        if not m.group(1).isdigit() or int(m.group(1)) < 1:
            raise InputError(f"{text!r}: local:N needs a whole number of workers >= 1", where=where)
        return "local", int(m.group(1))
    # Dask's network schemes need host:port (a half-formed address makes Dask's Client
    # fail while it is being built, and its clean-up then prints a traceback); inproc is
    # Dask's in-process transport
    if re.fullmatch(r"(?:tcp|tls|ws|wss|ucx)://(?:\[[0-9a-fA-F:.]+\]|[\w.-]+):\d+/?", text):
        return text, None
    if re.fullmatch(r"inproc://\S+", text):
        return text, None
    if re.fullmatch(r"[\w.-]+:\d+", text):
        return f"tcp://{text}", None
    raise InputError(
        f"{text!r}: expected local, local:N or a scheduler address tcp://host:port", where=where
    )


@contextlib.contextmanager
def cluster(
    spec: str, *, timeout: float = DEFAULT_TIMEOUT_S, where: str = "cluster"
) -> Iterator[ClusterExecutor]:
    """Open a Dask cluster for a study's chunks; yields a `ClusterExecutor`.

    Arguments:
        spec: "local", "local:N" (N worker processes here, started and closed by this
            block) or a running scheduler's address ("tcp://host:port").
        timeout: seconds to wait for a scheduler to answer and for its first worker.
        where: the name bad input is reported under (the command passes "--cluster").

    Raises:
        InputError: Dask is not installed (the message says what to pip install), the spec
            is malformed, or no scheduler (or no worker) answered within `timeout`.
    """
    address, n = parse_spec(spec, where=where)
    if not (isinstance(timeout, int | float) and math.isfinite(timeout) and timeout > 0):
        raise InputError(f"timeout must be a number of seconds > 0, got {timeout!r}", where=where)
    try:
        import distributed
    except ImportError:
        raise InputError(f"running on a cluster needs Dask: {INSTALL}", where=where) from None
    with contextlib.ExitStack() as stack:
        if address == "local":
            n = n or usable_cores()
            local = distributed.LocalCluster(
                n_workers=n,
                threads_per_worker=1,
                processes=True,
                dashboard_address=None,
                silence_logs=logging.ERROR,
            )
            stack.callback(local.close)
            client = distributed.Client(local, set_as_default=False)
            label = f"local:{n}"
        else:
            client = _connect(distributed, address, timeout, where)
            label = address
        stack.callback(client.close)
        try:
            client.wait_for_workers(1, timeout=timeout)
        except (TimeoutError, OSError):
            raise InputError(
                f"{label}: the scheduler has no worker after {timeout:g} s", where=where
            ) from None
        ex = ClusterExecutor(client, label)
        stack.callback(ex.shutdown, wait=False)
        yield ex


def _connect(distributed, address, timeout, where):
    m = re.fullmatch(r"(?:tcp|tls)://\[?([^\]/]+?)\]?(?::\d+)?/?", address)
    if m:
        try:
            socket.getaddrinfo(m.group(1), None)
        except (socket.gaierror, UnicodeError):
            raise InputError(f"{address}: unknown host {m.group(1)!r}", where=where) from None
    # distributed logs each failed try before it raises: one error line is enough here
    log = logging.getLogger("distributed")
    level = log.level
    log.setLevel(logging.CRITICAL)
    try:
        return distributed.Client(address, timeout=timeout, set_as_default=False)
    except (OSError, TimeoutError, ValueError):
        raise InputError(
            f"{address}: no Dask scheduler answered within {timeout:g} s; is one running there?",
            where=where,
        ) from None
    finally:
        log.setLevel(level)


# ------------------------------------------------------------------------------------------
# The chunks as tasks


def runtime_state() -> dict:
    """The caller's settings that shape a compiled chunk, for its workers to copy: Equinox's
    error mode and the persistent compilation cache folder (or None)."""
    try:
        from equinox import _errors

        on_error = getattr(_errors, "EQX_ON_ERROR", None)
    except ImportError:  # pragma: no cover - another equinox layout
        on_error = None
    return {"eqx_on_error": on_error, "cache": jax.config.jax_compilation_cache_dir or None}


def _match_runtime(state: dict) -> None:
    if state["cache"] and not jax.config.jax_compilation_cache_dir:
        if os.path.isdir(state["cache"]):  # this machine's, or one shared with it
            jax.config.update("jax_compilation_cache_dir", state["cache"])
        else:
            from .._runtime import command_runtime

            command_runtime()  # this worker's own cache folder
    if state["eqx_on_error"] is not None:
        from equinox import _errors

        _errors.EQX_ON_ERROR = state["eqx_on_error"]


def host_arrays(tree):
    """A pytree with its array leaves as numpy arrays (what a task sends)."""
    return jax.tree_util.tree_map(lambda x: np.asarray(x) if eqx.is_array(x) else x, tree)


def _chunk_task(state, model, effects, spec, P, F, A, shared):
    """One chunk on a worker: (metrics, traces) as numpy, and who solved it with how many
    traces of the chunk function so far (the compile-once check)."""
    from ._compiles import trace_counts
    from ._points import solve_chunk

    _match_runtime(state)

    def to_jax(tree):
        return jax.tree_util.tree_map(lambda x: jnp.asarray(x) if eqx.is_array(x) else x, tree)

    m, tr = solve_chunk(to_jax(model), to_jax(effects), spec, P, F, A, shared)
    who = f"{socket.gethostname()}:{os.getpid()}"
    return m, tr, who, trace_counts()["chunk"]


def map_chunks(executor, model, effects, spec, P, F, A, shared, chunks, progress):
    """Submit every chunk (index arrays into P, F, A) to `executor`; returns (metrics per
    chunk, traces per chunk, info) in chunk order. info: workers used and the most traces
    of the chunk function any of them made. A failed chunk raises `ChunkError`."""
    state = runtime_state()
    model, effects = host_arrays(model), host_arrays(effects)
    futs = {
        executor.submit(_chunk_task, state, model, effects, spec, P[i], F[i], A[i], shared): c
        for c, i in enumerate(chunks)
    }
    results: list = [None] * len(chunks)
    try:
        for done, fut in enumerate(cf.as_completed(futs), 1):
            c = futs[fut]
            try:
                results[c] = fut.result()
            except Exception as e:  # a task's error, or its worker lost
                raise ChunkError(_failed(c, len(chunks), F[chunks[c]], e)) from e
            if progress is not None:
                progress(done, len(chunks))
    finally:
        for fut in futs:
            fut.cancel()
    traces: dict[str, int] = {}
    for _, _, who, n in results:
        traces[who] = max(n, traces.get(who, 0))
    info = {"workers_used": len(traces), "chunk_traces_max": max(traces.values(), default=0)}
    return [r[0] for r in results], [r[1] for r in results], info


def _failed(c, n, freqs, e) -> str:
    text = (str(e).strip().splitlines() or [""])[0][:300]
    return (
        f"chunk {c + 1} of {n} ({freqs.size} points, {np.min(freqs):g}-{np.max(freqs):g} Hz) "
        f"failed on the cluster: {type(e).__name__}: {text}"
    )
