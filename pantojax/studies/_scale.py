"""Scale: many parameter sets x a frequency sweep in one chunked call, timed."""

import time
from collections.abc import Callable, Sequence

import jax
import numpy as np

from .._params import Pantograph
from ._results import StudyResult
from ._run import run_study
from ._varied import check_keys, get_value

SCALE_KEYS = (
    "head.K_h",
    "head.B_h",
    "head.B_hc",
    "head.BRKWY",
    "head.m_h",
    "frame.B_b",
    "frame.B_bc",
)
SCALE_FREQUENCIES = tuple(1.0 + 0.5 * i for i in range(17))  # 1 ... 9 Hz


def random_parameter_sets(
    model: Pantograph,
    n: int,
    *,
    keys: Sequence[str] = SCALE_KEYS,
    spread: float = 0.2,
    seed: int = 0,
) -> dict[str, np.ndarray]:
    """`n` parameter sets, each key log-uniform within a factor (1 +- spread) of nominal."""
    if not (isinstance(n, int) and n >= 1):
        raise ValueError(f"n must be a positive integer, got {n!r}")
    if not 0 <= spread < 1:
        raise ValueError(f"spread must lie in [0, 1), got {spread!r}")
    check_keys(list(keys), where="keys")
    rng = np.random.default_rng(seed)
    lo, hi = np.log1p(-spread), np.log1p(spread)
    return {k: float(get_value(model, k)) * np.exp(rng.uniform(lo, hi, n)) for k in keys}


def cpu_seconds() -> float:
    """User plus system CPU time of this process so far, s (resource.getrusage)."""
    import resource

    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def peak_rss_mb() -> float:
    """The process's peak resident memory so far, MB (resource.getrusage)."""
    import resource
    import sys

    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return rss / (1024.0**2 if sys.platform == "darwin" else 1024.0)


def scale_study(
    model: Pantograph,
    *,
    height: float,
    n: int = 50,
    frequencies=SCALE_FREQUENCIES,
    amplitude: float = 0.005,
    duration: float = 3.0,
    settle: float = 1.0,
    sample_rate: float = 500.0,
    chunk_size: int = 64,
    spread: float = 0.2,
    seed: int = 0,
    hold_uplift: float | None = None,
    progress: Callable[[int, int], None] | None = None,
    **kwargs,
) -> tuple[StudyResult, dict]:
    """`n` random parameter sets (`random_parameter_sets`) x `frequencies` in one chunked,
    vmapped call, timed, with the process's peak memory.

    Returns:
        (result, resources): resources holds points, elapsed_s (wall clock, compile
        included), cpu_s (this process's user + system CPU time: wall time on a shared
        machine also counts other jobs),
        compile_s (the first chunk's extra time over a later one, estimated), points_per_s,
        rss_before_mb and peak_rss_mb.
    """
    sets = random_parameter_sets(model, n, spread=spread, seed=seed)
    rss0 = peak_rss_mb()
    times = []

    def tick(done, total):
        times.append(time.perf_counter())
        if progress is not None:
            progress(done, total)

    t0, c0 = time.perf_counter(), cpu_seconds()
    res = run_study(
        model,
        height=height,
        param_sets=sets,
        frequencies=frequencies,
        amplitudes=[amplitude],
        duration=duration,
        settle=settle,
        sample_rate=sample_rate,
        chunk_size=chunk_size,
        hold_uplift=hold_uplift,
        progress=tick,
        **kwargs,
    )
    elapsed, cpu = time.perf_counter() - t0, cpu_seconds() - c0
    steps = np.diff([t0, *times])
    compile_s = float(steps[0] - np.median(steps[1:])) if steps.size > 1 else None
    resources = {
        "parameter_sets": int(n),
        "frequencies": int(np.size(frequencies)),
        "points": len(res),
        "chunk_size": int(chunk_size),
        "batch": res.settings["batch"],
        "elapsed_s": elapsed,
        "cpu_s": cpu,
        "compile_s_estimate": compile_s,
        "points_per_s": len(res) / elapsed,
        "rss_before_mb": rss0,
        "peak_rss_mb": peak_rss_mb(),
        "devices": [str(d) for d in jax.devices()],
        "all_ok": bool(np.all(res.columns["ok"])),
    }
    if "executor" in res.settings:  # cpu_s above is this process's only
        resources["executor"] = res.settings["executor"]
    return res, resources
