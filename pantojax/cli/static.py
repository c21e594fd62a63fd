"""`python -m pantojax static`: the static uplift curve F_c(y_c) of Eq. (2.3), Fig. 3.7."""

import argparse

import jax.numpy as jnp
import numpy as np

from .._config import Config, load_config
from .._output import atomic_target
from .._static import uplift, uplift_curve
from ._options import (
    DEFAULT_GRID,
    add_height_options,
    check_finite,
    default_heights,
    preten_line,
    resolve_heights,
)
from ._parser import add_common, check_new_file, emit_json

HELP = "static uplift F_c over control-bar height (Fig. 3.7)"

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
