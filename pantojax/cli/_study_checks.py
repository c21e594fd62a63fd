"""The option checks of `python -m pantojax study`: bad input -> InputError naming the
option and the value."""

import math
import sys

import numpy as np

from .._config import check_value
from .._errors import InputError
from .._geometry import height_range
from .._keys import key_check
from .._loads import RAM_STROKE_M
from .._output import check_output_dir
from ._options import numbers, positive
from ._parser import check_new_file


def param(text: str, where: str = "--param") -> tuple[str, list[float]]:
    from ..studies import check_keys

    if "=" not in text:
        raise InputError(f"{text!r} must be KEY=V1,V2,... (e.g. head.B_hc=0,10,20)", where=where)
    key, vals = text.split("=", 1)
    key = key.strip()
    try:
        check_keys([key], where=where)
    except InputError as e:
        raise InputError(str(e).split(": ", 1)[1] + f" (in {text!r})", where=where) from None
    values = numbers(vals, f"{where} {key}")
    for v in values:
        check_value(key, v, where)
    check = key_check(key)
    if key in ("wire.stiffness", "operating.height") or check == "positive":
        positive(values, f"{where} {key}")
    elif key == "wire.damping" or check == "non-negative":
        positive(values, f"{where} {key}", allow_zero=True)
    return key, values


# Config keys whose values must stay below another's (`pantojax._config`'s relations): a
# centre of mass on its link, the stops stiffer than the break-away spring.
_BELOW = (("frame.r1", "frame.l1"), ("frame.r2", "frame.l2"), ("head.K_h", "head.K_hstf"))


def check_relations(model, params: dict, where: str = "--param") -> None:
    """Each grid value of a key in `_BELOW` against the other key's values (its --param
    values, else the config's): a point the config would refuse is refused here too."""
    from .._keys import model_leaf

    def vals(key):
        return params.get(key, [float(model_leaf(model, key))])

    if "operating.height" in params:  # the frame must reach every grid height
        low, high = height_range(model.frame)
        for h in params["operating.height"]:
            if not low < h < high:
                raise InputError(
                    f"operating.height = {h:g} m is outside the reachable range {low:.3f} <"
                    f" y_c < {high:.3f} m of the config's frame", where=where
                )
    for lo, hi in _BELOW:
        if lo in params or hi in params:
            a, b = max(vals(lo)), min(vals(hi))
            if not a < b:
                raise InputError(
                    f"{lo} = {a:g} must stay below {hi} = {b:g} at every grid point", where=where
                )


def out_dir(path: str | None, overwrite: bool) -> str | None:
    if path is not None:
        check_output_dir(path, what="--out", overwrite=overwrite)
    return path


def amplitudes(args, vals, where="--amplitude", *, allow_zero=False):
    """Excitation amplitudes, m: >= 0 (or > 0), within the rig's ram stroke when the rig's
    ram drives, and within the frame's reach (0.5 m) for a moving wire or spring support."""
    positive(vals, where, allow_zero=allow_zero)
    rig = getattr(args, "contact", "rig") == "rig"
    limit, what = (RAM_STROKE_M, "the rig's ram stroke") if rig else (0.5, "the frame's reach")
    for v in np.atleast_1d(vals):
        if v > limit:
            raise InputError(
                f"{v:g} m is beyond {what} (amplitudes up to {limit:g} m)", where=where
            )
    return vals


def height_of(args, cfg) -> float:
    h = cfg.height_m if args.height is None else float(args.height)
    lo, hi = height_range(cfg.model.frame)
    if not (math.isfinite(h) and lo < h < hi):
        raise InputError(
            f"height {h:g} m is outside the reachable range {lo:.3f} < y_c < "
            f"{hi:.3f} m of {cfg.path}",
            where="--height",
        )
    return h


def check_times(args) -> None:
    if not (math.isfinite(args.duration) and args.duration > 0):
        raise InputError(f"{args.duration:g} must be > 0 s", where="--duration")
    if not (math.isfinite(args.settle) and 0 <= args.settle < args.duration):
        raise InputError(
            f"{args.settle:g} must lie in [0, --duration = {args.duration:g}) s", where="--settle"
        )
    if not (math.isfinite(args.sample_rate) and args.sample_rate > 0):
        raise InputError(f"{args.sample_rate:g} must be > 0 Hz", where="--sample-rate")
    if args.duration * args.sample_rate > 2_000_000:
        raise InputError(
            f"{args.duration:g} s at {args.sample_rate:g} Hz is more than 2e6 samples a run",
            where="--sample-rate",
        )


def check_contact(args) -> None:
    if getattr(args, "stiffness", None) is not None:
        positive([args.stiffness], "--stiffness")
    if getattr(args, "damping", None) is not None:
        positive([args.damping], "--damping", allow_zero=True)


def chunk_size(args) -> int:
    if args.chunk_size < 1:
        raise InputError(f"{args.chunk_size} must be a whole number >= 1", where="--chunk-size")
    return args.chunk_size


def held_uplift(args, cfg):
    if args.fixed_preten:
        return None
    return cfg.uplift_target_N


def sayer(args):
    quiet = args.json

    def say(*msg):
        if not quiet:
            print(*msg, file=sys.stderr, flush=True)

    return say


def solver_options(args):
    from .._simulate import SolverOptions

    for name in ("rtol", "atol"):
        v = getattr(args, name)
        if not (math.isfinite(v) and 0 < v < 1):
            raise InputError(f"{v:g} must lie in (0, 1)", where=f"--{name}")
    if args.max_steps < 1:
        raise InputError(f"{args.max_steps} must be >= 1", where="--max-steps")
    return SolverOptions(rtol=args.rtol, atol=args.atol, max_steps=args.max_steps)


def sensitivity_keys(args) -> list[str]:
    """--params: physical parameters of the frame, head or rig (default: all of them)."""
    from ..studies import check_keys, physical_keys

    keys = physical_keys()
    if args.params:
        keys = [k.strip() for k in args.params.split(",") if k.strip()]
        check_keys(keys, where="--params")
        bad = [k for k in keys if k not in physical_keys()]
        if bad:
            raise InputError(
                f"{bad[0]!r} is not a physical parameter of the frame, head or rig",
                where="--params",
            )
    return keys


def cluster_of(args):
    """A context manager yielding the executor --cluster asks for (None without it)."""
    import contextlib

    if getattr(args, "cluster", None) is None:
        return contextlib.nullcontext(None)
    t = args.cluster_timeout
    if not (math.isfinite(t) and t > 0):
        raise InputError(f"{t:g} must be a number of seconds > 0", where="--cluster-timeout")
    from ..studies import cluster

    return cluster(args.cluster, timeout=t, where="--cluster")


def run_options(args, cfg):
    """The options every solving study checks, in this order: times, contact, chunk size,
    height, solver, --out, --plot. Returns (chunk size, height, SolverOptions, out)."""
    check_times(args)
    check_contact(args)
    chunk = chunk_size(args)
    height = height_of(args, cfg)
    opts = solver_options(args)
    out = out_dir(args.out, args.overwrite)
    check_new_file(args.plot, overwrite=args.overwrite)
    return chunk, height, opts, out
