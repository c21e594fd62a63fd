"""CPU runtime choice, made before JAX starts its backend.

Measured on this project's workloads (benchmarks/jax_versions.md, and the fit on 2 cores):
jaxlib 0.6's classic CPU runtime (`--xla_cpu_use_thunk_runtime=false`) runs the small,
step-by-step ODE loops of this model 2-3x faster than the thunk runtime that later jaxlib
releases made the only one, and it runs a batch of solves fastest one after another
(`lax.map`) rather than vmapped in lockstep. The flag is set only where the installed jaxlib
still has it, and never over a user's own XLA_FLAGS setting.
"""

import os
from importlib.metadata import PackageNotFoundError, version

_FLAG = "--xla_cpu_use_thunk_runtime=false"


def _jaxlib_version() -> tuple[int, int]:
    try:
        parts = version("jaxlib").split(".")[:2]
        return int(parts[0]), int(parts[1])
    except (PackageNotFoundError, ValueError):
        return (99, 0)


def prefer_classic_cpu_runtime() -> None:
    if _jaxlib_version() >= (0, 7):
        return
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_cpu_use_thunk_runtime" not in flags:
        os.environ["XLA_FLAGS"] = f"{flags} {_FLAG}".strip()


def classic_cpu_runtime() -> bool:
    """Whether the classic runtime is in use (then sequential maps beat vmap)."""
    return _jaxlib_version() < (0, 7) and _FLAG in os.environ.get("XLA_FLAGS", "")
