"""`python -m pantojax static`: the static uplift curve F_c(y_c) of Eq. (2.3), Fig. 3.7.

Also home of the height options that `linear` shares (--heights, --range, --overwrite).
"""

import argparse
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._config import Config, load_config
from ._errors import InputError
from ._geometry import delta3, height_range, theta1_from_height
from ._output import atomic_target
from ._static import uplift
from .cli import add_common, check_new_file, emit_json

HELP = "static uplift F_c over control-bar height (Fig. 3.7)"

# The default grid: 0.3 to 3.4 m in 0.1 m steps, the working range of the BS129. Below it
# the frame is nearly housed; above it the links approach full stretch (delta3 falls from
# 1.4 m/rad at 3.4 m to 0 at 3.75 m) and the curve turns steeply up. For another geometry
# the grid keeps only heights the linkage reaches with delta3 above MIN_DELTA3.
DEFAULT_GRID = (0.3, 3.4, 0.1)
MIN_DELTA3 = 0.2  # m/rad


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
        if not (math.isfinite(n) and n == int(n) and n >= 2):
            raise InputError(f"N must be a whole number >= 2, got {n:g}", where=where)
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


@eqx.filter_jit
def uplift_curve(model, heights):
    """F_c at each height, N: one compiled, vmapped evaluation."""
    return jax.vmap(lambda y: uplift(model, y))(heights)


def preten_line(cfg: Config) -> str:
    preten = float(cfg.model.frame.preten)
    if cfg.uplift_target_N is None:
        return f"PRETEN = {preten:.2f} N (as written)"
    return (
        f"PRETEN = {preten:.2f} N (calibrated to {cfg.uplift_target_N:g} N at"
        f" {cfg.height_m:g} m; written {cfg.preten_written_N:g} N)"
    )


def build(p: argparse.ArgumentParser) -> None:
    add_common(p)
    lo, hi, step = DEFAULT_GRID
    add_height_options(p, default_help=f"default {lo:g} to {hi:g} in {step:g} m steps")


def run(args: argparse.Namespace) -> int:
    cfg = load_config(args.config)
    heights = resolve_heights(args, cfg)
    check_new_file(args.plot, overwrite=args.overwrite)
    where = "--heights" if args.range is None else "--range"
    F = np.asarray(uplift_curve(cfg.model, jnp.asarray(heights)))
    check_finite(where, heights, F)
    if args.json:
        emit_json([{"height_m": float(h), "uplift_N": float(f)} for h, f in zip(heights, F)])
    else:
        print(f"Static uplift F_c(y_c), {cfg.path}")
        print(preten_line(cfg))
        print(f"{'height_m':>10}  {'uplift_N':>10}")
        for h, f in zip(heights, F):
            print(f"{h:10.3f}  {f:10.3f}")
    if args.plot:
        _plot(args.plot, cfg, heights, F)
        if not args.json:
            print(f"wrote {args.plot}")
    return 0


def _plot(path: str, cfg: Config, heights: np.ndarray, F: np.ndarray) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    # A smooth curve over the default grid widened to take in every height asked for, with
    # the heights asked for marked on it.
    grid = default_heights(cfg)
    lo, hi = min(grid.min(), heights.min()), max(grid.max(), heights.max())
    ys = np.linspace(lo, hi, 300)
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    ax.plot(
        ys, np.asarray(uplift_curve(cfg.model, jnp.asarray(ys))), color="C0", label="theory (2.3)"
    )
    ax.plot(heights, F, "o", color="C0", markersize=3, label="heights asked for")
    h0 = cfg.height_m
    F0 = float(uplift(cfg.model, h0))
    label = (
        f"calibration: {F0:.0f} N at {h0:g} m"
        if cfg.uplift_target_N is not None
        else f"operating point: {F0:.1f} N at {h0:g} m"
    )
    ax.plot([h0], [F0], "*", color="C3", markersize=12, label=label)
    ax.set_xlabel("control-bar height $y_c$ (m)")
    ax.set_ylabel("static uplift $F_c$ (N)")
    ax.set_title("BS129 static force-deflection (Fig. 3.7)")
    ax.grid(True, alpha=0.3)
    ax.legend(title=preten_line(cfg).split(" (")[0], fontsize=8, title_fontsize=8)
    fig.tight_layout()
    with atomic_target(path) as tmp:
        fig.savefig(tmp)
    plt.close(fig)
