"""Options and checks more than one command shares: the heights (--heights, --range), the
comma-separated number lists and positive values of the studies, the PRETEN line."""

import argparse
import math

import jax
import jax.numpy as jnp
import numpy as np

from .._config import Config
from .._errors import InputError
from .._geometry import delta3, height_range, theta1_from_height

# The default grid: 0.3 to 3.4 m in 0.1 m steps, the working range of the BS129. Below it
# the frame is nearly housed; above it the links approach full stretch (delta3 falls from
# 1.4 m/rad at 3.4 m to 0 at 3.75 m) and the curve turns steeply up. For another geometry
# the grid keeps only heights the linkage reaches with delta3 above MIN_DELTA3.
DEFAULT_GRID = (0.3, 3.4, 0.1)
MIN_DELTA3 = 0.2  # m/rad

# The most heights --range asks for.
MAX_HEIGHTS = 100_000


def add_height_options(p: argparse.ArgumentParser, *, default_help: str) -> None:
    """--heights H ... or --range LO HI N, and --overwrite for --plot."""
    g = p.add_mutually_exclusive_group()
    g.add_argument(
        "--heights",
        nargs="+",
        type=float,
        metavar="H",
        help=f"control-bar heights, m ({default_help})",
    )
    g.add_argument(
        "--range",
        nargs=3,
        type=float,
        metavar=("LO", "HI", "N"),
        help="N evenly spaced heights from LO to HI, m",
    )
    p.add_argument("--overwrite", action="store_true", help="let --plot replace an existing file")


def default_heights(cfg: Config) -> np.ndarray:
    """The documented default grid, restricted to where this config's linkage works."""
    lo, step_hi, step = DEFAULT_GRID
    grid = np.round(np.arange(lo, step_hi + step / 2, step), 10)
    frame = cfg.model.frame
    y_lo, y_hi = height_range(frame)
    grid = grid[(grid > y_lo) & (grid < y_hi)]
    d3 = np.asarray(
        jax.vmap(lambda y: delta3(frame, theta1_from_height(frame, y)))(jnp.asarray(grid))
    )
    return grid[d3 > MIN_DELTA3]


def resolve_heights(args: argparse.Namespace, cfg: Config, default=None) -> np.ndarray:
    """The heights asked for, checked against the reachable range.

    Raises:
        InputError: naming --heights or --range and the value.
    """
    if args.heights is not None:
        where, hs = "--heights", np.asarray(args.heights, dtype=float)
    elif args.range is not None:
        where = "--range"
        lo, hi, n = args.range
        if not (math.isfinite(n) and n == int(n) and 2 <= n <= MAX_HEIGHTS):
            raise InputError(f"N must be a whole number from 2 to {MAX_HEIGHTS}, got {n:g}",
                             where=where)
        if not hi > lo:
            raise InputError(f"HI ({hi:g}) must exceed LO ({lo:g})", where=where)
        hs = np.linspace(lo, hi, int(n))
    else:
        return default_heights(cfg) if default is None else np.asarray(default, dtype=float)
    y_lo, y_hi = height_range(cfg.model.frame)
    for h in hs:
        if not (math.isfinite(h) and y_lo < h < y_hi):
            raise InputError(
                f"height {h:g} m is outside the reachable range"
                f" {y_lo:.3f} < y_c < {y_hi:.3f} m of {cfg.path}",
                where=where,
            )
    return hs


def check_finite(where: str, heights: np.ndarray, *columns: np.ndarray) -> None:
    """No silent NaN or inf in a result (it happens only right at full stretch)."""
    for col in columns:
        bad = ~np.isfinite(col)
        if bad.any():
            h = float(heights[np.argmax(bad)])
            raise InputError(
                f"the model is singular at height {h:g} m (links almost in line);"
                " choose a lower height",
                where=where,
            )


def preten_line(cfg: Config) -> str:
    preten = float(cfg.model.frame.preten)
    if cfg.uplift_target_N is None:
        return f"PRETEN = {preten:.2f} N (as written)"
    return (
        f"PRETEN = {preten:.2f} N (calibrated to {cfg.uplift_target_N:g} N at"
        f" {cfg.height_m:g} m; written {cfg.preten_written_N:g} N)"
    )


def numbers(text: str, where: str) -> list[float]:
    try:
        vals = [float(x) for x in str(text).split(",") if x.strip() != ""]
    except ValueError:
        raise InputError(
            f"{text!r} is not a comma-separated list of numbers", where=where
        ) from None
    if not vals:
        raise InputError(f"{text!r} holds no numbers", where=where)
    for v in vals:
        if not math.isfinite(v):
            raise InputError(f"{text!r}: {v!r} is not finite", where=where)
    return vals


def positive(vals, where, *, allow_zero=False):
    for v in np.atleast_1d(vals):
        if not (v >= 0 if allow_zero else v > 0):
            need = ">= 0" if allow_zero else "> 0"
            raise InputError(f"{v:g} must be {need}", where=where)
    return vals
