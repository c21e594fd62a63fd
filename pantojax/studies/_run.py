"""The entry functions of a study: a list of points (`run_points`), every combination of
parameter sets, frequencies and amplitudes (`run_study`) and an outer product (`run_grid`)."""

import dataclasses
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import Executor

import numpy as np

from .._loads import (
    CONTACTS,
)
from .._params import Pantograph
from .._rig import Effect
from .._simulate import SolverOptions
from ._cluster import map_chunks
from ._points import (
    METRICS,
    SUSPENSIONS,
    TRACE_CHANNELS,
    WIRE_DAMPING,
    WIRE_STIFFNESS,
    _Spec,
    solve_chunk,
)
from ._results import StudyResult
from ._varied import check_keys


def grid_points(params: Mapping[str, Sequence[float]] | None = None) -> dict[str, np.ndarray]:
    """The outer product of per-key values, as parameter sets (key -> array of sets)."""
    params = dict(params or {})
    if not params:
        return {}
    mesh = np.meshgrid(*[np.asarray(v, dtype=float) for v in params.values()], indexing="ij")
    return {k: m.ravel() for k, m in zip(params, mesh)}


def run_points(
    model: Pantograph,
    *,
    height: float,
    frequencies,
    amplitudes,
    param_sets: Mapping[str, Sequence[float]] | None = None,
    duration: float = 5.0,
    settle: float = 1.0,
    sample_rate: float = 500.0,
    contact: str = "wire",
    stiffness: float = WIRE_STIFFNESS,
    damping: float = WIRE_DAMPING,
    suspension: str = "stops",
    hold_uplift: float | None = None,
    effects: tuple[Effect, ...] = (),
    chunk_size: int = 32,
    options: SolverOptions = SolverOptions(),
    keep: Sequence[str] = (),
    batch: str = "vmap",
    progress: Callable[[int, int], None] | None = None,
    executor: Executor | None = None,
) -> StudyResult:
    """Solve a list of study points, chunked and vmapped.

    Point i is (the i-th value of every `param_sets` key, frequencies[i], amplitudes[i]);
    scalars broadcast. `run_study` builds the usual outer product on top of this.

    Arguments:
        model: the pantograph.
        height: static operating control-bar height, m.
        frequencies: excitation frequency of each point, Hz.
        amplitudes: excitation amplitude (wire or ram displacement) of each point, m.
        param_sets: key -> value of each point; keys as in `study_keys()`.
        duration: seconds simulated from rest; metrics use t >= settle.
        sample_rate: samples per second of the saved (metric) grid.
        contact: "wire" (one-sided WireLoad on m_h), "spring" (two-sided, on m_h), "rig"
            (RamLoad: the test rig's K_f on the reduced mass m_red).
        stiffness, damping: the wire or spring contact, N/m and N s/m.
        suspension: "stops" (the stop law 3.1) or "linear" (`LinearSuspension`).
        hold_uplift: if given, PRETEN is re-solved at every point so the static uplift at
            the height stays at this value, N (as the experimenters set the spring).
        effects: extra model augmentations.
        chunk_size: points per compiled vmapped solve.
        options: solver settings.
        keep: channels to return as traces (of `TRACE_CHANNELS`, or "separation_m").
        batch: how a chunk runs its points inside its one compiled call: "vmap" (in
            lockstep, what accelerators want) or "map" (`jax.lax.map`, one after another:
            on a CPU no lane waits for the slowest; docs/studies.md compares them).
        progress: called as progress(chunks done, chunks) after each chunk.
        executor: None (the chunks one after another in this process) or an executor
            (`pantojax.studies.cluster(...)` yields one for a Dask cluster; any
            `concurrent.futures.Executor` whose processes import pantojax will do): every
            chunk is one task, the results identical to this process's own.

    Returns:
        A `StudyResult` in the order of the points. Metrics of a point whose solve failed
        are NaN and its `ok` is False.
    """
    _check_options(
        contact=contact,
        suspension=suspension,
        duration=duration,
        settle=settle,
        sample_rate=sample_rate,
        chunk_size=chunk_size,
        batch=batch,
        keep=keep,
    )
    keys, F, A, P = _point_arrays(frequencies, amplitudes, param_sets)
    n = F.size
    # Solve like with like: a vmapped solve steps until its slowest member is done, so the
    # points are chunked in order of frequency and amplitude, then put back.
    order = np.lexsort((A, F))
    ts = np.arange(int(round(duration * sample_rate)) + 1) / sample_rate
    spec = _Spec(keys, contact, suspension, hold_uplift, options, tuple(keep), batch)
    shared = (float(height), float(stiffness), float(damping), ts, float(settle))
    chunks = _chunk_indices(order, chunk_size)
    n_chunks = len(chunks)
    t0 = time.perf_counter()
    if executor is None:
        outs, trs = _solve_chunks(
            lambda i: solve_chunk(model, effects, spec, P[i], F[i], A[i], shared), chunks, progress
        )
    else:
        outs, trs, ran = map_chunks(
            executor, model, effects, spec, P, F, A, shared, chunks, progress
        )
    elapsed = time.perf_counter() - t0
    columns, traces = _gather(keys, F, A, P, order, outs, trs if keep else None)
    settings = {
        "height_m": float(height),
        "contact": contact,
        "stiffness_N_per_m": float(stiffness) if contact != "rig" else None,
        "damping_Ns_per_m": float(damping) if contact != "rig" else None,
        "suspension": suspension,
        "hold_uplift_N": hold_uplift,
        "duration_s": float(duration),
        "settle_s": float(settle),
        "sample_rate_hz": float(sample_rate),
        "points": int(n),
        "chunk_size": int(chunk_size),
        "chunks": int(n_chunks),
        "batch": batch,
        "solver": dataclasses.asdict(options),
        "effects": [type(e).__name__ for e in effects],
        "elapsed_s": elapsed,
        "all_ok": bool(np.all(columns["ok"])),
    }
    if executor is not None:
        settings["executor"] = {"on": getattr(executor, "spec", type(executor).__name__), **ran}
    return StudyResult(columns, keys, settings, np.asarray(ts) if keep else None, traces)


def _gather(keys, F, A, P, order, outs, trs):
    """The chunks' outputs back in the order of the points: (columns, traces or None)."""
    n = F.size
    inv = np.empty(n, dtype=int)
    inv[order] = np.arange(n)

    def gather(parts):
        return np.concatenate(parts)[:n][inv]

    columns: dict[str, np.ndarray] = {k: P[:, i] for i, k in enumerate(keys)}
    columns["frequency_hz"] = F
    columns["amplitude_m"] = A
    for name in (*METRICS, "static_contact_force_N", "ok", "num_steps"):
        columns[name] = gather([o[name] for o in outs])
    traces = {k: gather([t[k] for t in trs]) for k in trs[0]} if trs is not None else None
    return columns, traces


def _check_options(*, contact, suspension, duration, settle, sample_rate, chunk_size, batch, keep):
    if contact not in CONTACTS:
        raise ValueError(f"contact must be one of {CONTACTS}, got {contact!r}")
    if suspension not in SUSPENSIONS:
        raise ValueError(f"suspension must be one of {SUSPENSIONS}, got {suspension!r}")
    if not duration > 0:
        raise ValueError(f"duration must be > 0, got {duration!r}")
    if not 0 <= settle < duration:
        raise ValueError(f"settle must lie in [0, duration), got {settle!r}")
    if not sample_rate > 0:
        raise ValueError(f"sample_rate must be > 0, got {sample_rate!r}")
    if not (isinstance(chunk_size, int) and chunk_size >= 1):
        raise ValueError(f"chunk_size must be a positive integer, got {chunk_size!r}")
    if batch not in ("vmap", "map"):
        raise ValueError(f"batch must be 'vmap' or 'map', got {batch!r}")
    for k in keep:
        if k not in (*TRACE_CHANNELS, "separation_m"):
            raise ValueError(f"keep: unknown channel {k!r}")


def _point_arrays(frequencies, amplitudes, param_sets):
    """(keys, F, A, P): the points' frequencies, amplitudes and (points, keys) values,
    broadcast to one length and checked."""
    param_sets = dict(param_sets or {})
    check_keys(list(param_sets))
    keys = tuple(param_sets)
    arrays = [
        np.atleast_1d(np.asarray(v, dtype=float))
        for v in (frequencies, amplitudes, *param_sets.values())
    ]
    try:
        arrays = np.broadcast_arrays(*arrays)
    except ValueError:
        raise ValueError("frequencies, amplitudes and param_sets must have one length") from None
    F, A, *cols = arrays
    if F.ndim != 1:
        raise ValueError("frequencies, amplitudes and param_sets must be 1-D")
    for name, arr in (("frequencies", F), ("amplitudes", A)):
        if not np.all(np.isfinite(arr)) or np.any(arr < 0):
            raise ValueError(f"{name} must be finite and >= 0")
    P = np.stack(cols, axis=-1) if keys else np.zeros((F.size, 0))
    return keys, F, A, P


def _chunk_indices(order, chunk_size: int) -> list[np.ndarray]:
    """The points in `order`, `chunk_size` at a time (the last chunk padded by repeating its
    last point, so every chunk has one shape and the study compiles once)."""
    n = order.size
    n_chunks = -(-n // chunk_size)
    idx = np.concatenate([order, np.repeat(order[-1:], n_chunks * chunk_size - n)])
    return [idx[c * chunk_size : (c + 1) * chunk_size] for c in range(n_chunks)]


def _solve_chunks(solve, chunks, progress):
    """`solve(indices)` for each chunk, one after another; returns (metrics per chunk,
    traces per chunk)."""
    outs, trs = [], []
    for c, idx in enumerate(chunks):
        m, tr = solve(idx)
        outs.append(m)
        trs.append(tr)
        if progress is not None:
            progress(c + 1, len(chunks))
    return outs, trs


def run_study(
    model: Pantograph,
    *,
    frequencies,
    amplitudes,
    param_sets: Mapping[str, Sequence[float]] | None = None,
    **kwargs,
) -> StudyResult:
    """Every (parameter set, frequency, amplitude) combination, chunked and vmapped.

    Arguments:
        param_sets: key -> values, one value per parameter set (all the same length);
            `grid_points` makes an outer product of per-key values.
        frequencies, amplitudes: 1-D lists, Hz and m.
        **kwargs: as for `run_points` (height, duration, settle, contact, ...).

    Returns:
        A `StudyResult`, rows ordered parameter set (slowest), frequency, amplitude.
    """
    param_sets = {
        k: np.atleast_1d(np.asarray(v, dtype=float)) for k, v in (param_sets or {}).items()
    }
    check_keys(list(param_sets))
    lens = {len(v) for v in param_sets.values()}
    if len(lens) > 1:
        raise ValueError(f"param_sets: every key needs the same number of values, got {lens}")
    n_sets = lens.pop() if lens else 1
    freqs = np.atleast_1d(np.asarray(frequencies, dtype=float))
    amps = np.atleast_1d(np.asarray(amplitudes, dtype=float))
    for name, arr in (("frequencies", freqs), ("amplitudes", amps)):
        if arr.ndim != 1 or arr.size == 0:
            raise ValueError(f"{name} must be a non-empty 1-D list")
    S, F, A = (x.ravel() for x in np.meshgrid(np.arange(n_sets), freqs, amps, indexing="ij"))
    return run_points(
        model,
        frequencies=F,
        amplitudes=A,
        param_sets={k: v[S] for k, v in param_sets.items()},
        **kwargs,
    )


def run_grid(
    model: Pantograph,
    *,
    params: Mapping[str, Sequence[float]] | None = None,
    frequencies,
    amplitudes,
    **kwargs,
) -> StudyResult:
    """`run_study` over the outer product of `params` (key -> values) x frequencies x
    amplitudes."""
    return run_study(
        model,
        param_sets=grid_points(params),
        frequencies=frequencies,
        amplitudes=amplitudes,
        **kwargs,
    )
