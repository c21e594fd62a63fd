"""Independent jobs in a thread per core (the diagnosis's refits and score solves).

A job here spends much of its time tracing and compiling its own JAX programs, which is
Python and holds one core, while the solves it dispatches run on the host devices without
the GIL: two such jobs side by side keep both cores of a 2-core machine busy. Jobs are
independent, so the results are those of running them one after another."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor

from pantojax import cpu_devices


def thread_map(fn: Callable, items: Sequence) -> list:
    """[fn(x) for x in items], in a thread per host device (at most one per item); on Ctrl-C
    or an exception the jobs not yet started are cancelled, and the call does not wait for
    those running."""
    items = list(items)
    workers = max(1, min(len(items), len(cpu_devices())))
    if workers == 1:
        return [fn(x) for x in items]
    ex = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="pantojax")
    try:
        out = list(ex.map(fn, items))
    except BaseException:
        ex.shutdown(wait=False, cancel_futures=True)
        raise
    ex.shutdown()
    return out
