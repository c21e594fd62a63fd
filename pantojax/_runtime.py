"""Runtime choices made before JAX starts its backend (and before numpy loads its BLAS).

* CPU runtime. Measured on this project's workloads (benchmarks/jax_versions.md, and the fit
  on 2 cores): jaxlib 0.6's classic CPU runtime (`--xla_cpu_use_thunk_runtime=false`) runs
  the small, step-by-step ODE loops of this model 2-3x faster than the thunk runtime that
  later jaxlib releases made the only one, and it runs a batch of solves fastest one after
  another (`lax.map`) rather than vmapped in lockstep. The flag is set only where the
  installed jaxlib still has it, and never over a user's own XLA_FLAGS setting.
* All cores. Independent solves (a sweep's runs, a fit's windows) are spread over several
  XLA host devices, one per core (`pantojax._parallel`). Their number is fixed when JAX's
  backend starts, so it is set here, at import: `PANTOJAX_CPU_DEVICES=n` chooses it (1 turns
  the spreading off); a user's own `jax_num_cpu_devices` / `JAX_NUM_CPU_DEVICES` or
  `--xla_force_host_platform_device_count` is left alone, and so is a backend that has
  already started. Default: the cores this process may use, at most `MAX_CPU_DEVICES`.
* BLAS threads. numpy's OpenBLAS runs its QR and least squares multi-threaded; on a shared
  2-core machine that made a 10001 x 203 QR (the ram smoothing of one fit run) 1.7-6.0 s
  against 0.34 s single-threaded (measured under load). The cores belong to the XLA devices,
  so one BLAS thread is the default while numpy is not yet loaded; any of
  `OPENBLAS_NUM_THREADS`, `OMP_NUM_THREADS`, `MKL_NUM_THREADS` the user sets is kept.
"""

import os
import sys
import threading
from importlib.metadata import PackageNotFoundError, version

_FLAG = "--xla_cpu_use_thunk_runtime=false"
ENV_DEVICES = "PANTOJAX_CPU_DEVICES"
MAX_CPU_DEVICES = 32
_BLAS_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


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


def single_blas_thread() -> None:
    """One BLAS thread unless the user chose, or numpy (hence its BLAS) is already loaded."""
    if "numpy" in sys.modules or any(v in os.environ for v in _BLAS_VARS):
        return
    os.environ["OPENBLAS_NUM_THREADS"] = "1"


def usable_cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def requested_cpu_devices() -> int:
    """The number of host devices to ask for: PANTOJAX_CPU_DEVICES, else the usable cores
    (at most MAX_CPU_DEVICES). A malformed variable is bad input: one `error:` line, exit 2
    (it is read at import, before any command can catch it)."""
    raw = os.environ.get(ENV_DEVICES, "").strip()
    if raw:
        try:
            n = int(raw)
        except ValueError:
            n = 0
        if n < 1:
            msg = f"error: {ENV_DEVICES}: must be a whole number >= 1, got {raw!r}"
            print(msg, file=sys.stderr)
            raise SystemExit(2)
        return n
    return max(1, min(usable_cores(), MAX_CPU_DEVICES))


def use_all_cores(jax) -> int | None:
    """Ask for one XLA host device per core; returns the number asked for, or None where the
    user (or a started backend) already decided. Call right after `import jax`."""
    if "xla_force_host_platform_device_count" in os.environ.get("XLA_FLAGS", ""):
        return None
    if jax.config.jax_num_cpu_devices >= 0:  # the user's setting (or JAX_NUM_CPU_DEVICES)
        return None
    n = requested_cpu_devices()
    try:
        jax.config.update("jax_num_cpu_devices", n)
    except RuntimeError:  # the backend is already running: its devices stay as they are
        return None
    return n


ENV_CACHE = "PANTOJAX_COMPILATION_CACHE"


def cache_dir() -> str | None:
    """Where a command keeps compiled programs: `PANTOJAX_COMPILATION_CACHE` (a folder; `0`
    or `off` turns the cache off), else `$XDG_CACHE_HOME/pantojax/xla` (default
    `~/.cache/pantojax/xla`)."""
    raw = os.environ.get(ENV_CACHE, "").strip()
    if raw.lower() in ("0", "off", "no", "false"):
        return None
    if raw:
        return os.path.expanduser(raw)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "pantojax", "xla")


def command_runtime() -> str | None:
    """Settings for a command-line process (`python -m fit`, `python -m pantojax`), which
    owns its runtime; a library user's process is left alone.

    * A persistent compilation cache (`cache_dir`), so that a second run of a command
      (another dataset, the same programs) skips XLA's compile: the main job 21.0 s with the
      cache filled, 26.8 s with it empty, 28.0 s without (quiet 2-core machine,
      benchmarks/README.md). Left alone where the user set one (`jax_compilation_cache_dir`
      / `JAX_COMPILATION_CACHE_DIR`); skipped where the folder cannot be made. JAX's own
      threshold of 1 s (only programs that took that long to compile are written) is
      lowered to 0 (`_cache_every_program`): most of a command's programs compile in less,
      and the PRETEN calibration alone compiles about 60 eager operations. With JAX's own
      file cache a lower threshold (0.1 s) was unsafe: the diagnosis's threads wrote and
      read the same small programs' entries at once, and one thread read a half-written
      entry (JAX writes them in place). Entries are therefore written whole here (a
      temporary file renamed into place), so a reader finds an entry complete or not at
      all. A user's own `JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS` or
      `JAX_COMPILATION_CACHE_MAX_SIZE` leaves JAX's cache and threshold as they are.
    * Equinox's runtime checks (diffrax's checks of its save times and interval) as NaN
      selects instead of host callbacks, unless `EQX_ON_ERROR` is set: JAX does not cache a
      program that holds a callback. The commands build their save times themselves, and a
      failed solve is reported from diffrax's result code either way, so no error report is
      lost.

    Returns the cache folder in use (None: none set here)."""
    import jax

    if jax.config.jax_compilation_cache_dir or os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return None
    d = cache_dir()
    if d is None:
        return None
    try:
        os.makedirs(d, exist_ok=True)
    except OSError:
        return None
    if "EQX_ON_ERROR" not in os.environ:
        try:
            from equinox import _errors

            if getattr(_errors, "EQX_ON_ERROR", None) == "raise":
                _errors.EQX_ON_ERROR = "nan"
        except ImportError:  # pragma: no cover - another equinox layout: keep its default
            pass
    jax.config.update("jax_compilation_cache_dir", d)
    _cache_every_program(jax)
    return d


_USER_CACHE_VARS = ("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "JAX_COMPILATION_CACHE_MAX_SIZE")


def _cache_every_program(jax) -> bool:
    """Every compiled program into the persistent cache (threshold 0 s), each entry written
    whole (`command_runtime`). Left as JAX has it where the user set its threshold or a size
    bound (JAX's eviction), or where this JAX has no file cache to replace (then only
    programs that took 1 s to compile are written, as before). Returns whether it was set."""
    if any(v in os.environ for v in _USER_CACHE_VARS):
        return False
    try:
        from jax._src import compilation_cache, lru_cache
    except ImportError:  # pragma: no cover - another JAX layout: its own cache and threshold
        return False
    base = getattr(lru_cache, "LRUCache", None)
    suffix = getattr(lru_cache, "_CACHE_SUFFIX", None)
    if base is None or suffix is None or not hasattr(compilation_cache, "get_file_cache"):
        return False  # pragma: no cover

    class WholeEntryCache(base):
        """JAX's file cache (no eviction) whose entries are written to a temporary file and
        renamed into place (atomic on one file system)."""

        def put(self, key: str, val: bytes) -> None:
            if not key:
                raise ValueError("key cannot be empty")
            path = self.path / f"{key}{suffix}"
            if path.exists():
                return
            tmp = path.with_name(f".{path.name}.{os.getpid()}.{threading.get_ident()}.tmp")
            try:
                tmp.write_bytes(val)
                os.replace(tmp, path)
            finally:
                if tmp.exists():
                    tmp.unlink()

    def get_file_cache(path):
        return WholeEntryCache(path, max_size=-1), path

    compilation_cache.get_file_cache = get_file_cache
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    return True
