"""`python -m pantojax linear`: the linearised 2-mass parameters over height (Appendix C,
Table 2.1, Figs. 2.7-2.9)."""

import argparse

import jax.numpy as jnp
import numpy as np

from .._config import Config, load_config
from .._linear import linear_curve
from .._output import atomic_target
from ._options import (
    add_height_options,
    check_finite,
    default_heights,
    preten_line,
    resolve_heights,
)
from ._parser import add_common, check_new_file, emit_json

HELP = "linearised 2-mass parameters over height (Table 2.1, Figs. 2.7-2.9)"

TABLE_HEIGHTS = (1.0, 2.0, 3.0)  # m, the heights of Table 2.1

# (JSON field, LinearModel field, unit for the table)
FIELDS = (
    ("M_F_kg", "M_F", "kg"),
    ("K_F_N_m", "K_F", "N/m"),
    ("B_F_N_s_m", "B_F", "N s/m"),
    ("M_H_kg", "M_H", "kg"),
    ("K_H_N_m", "K_H", "N/m"),
    ("B_H_N_s_m", "B_H", "N s/m"),
)


def build(p: argparse.ArgumentParser) -> None:
    add_common(p)
    add_height_options(p, default_help="default: Table 2.1's 1 2 3")
    p.add_argument(
        "--head",
        choices=("nominal", "tangent"),
        default="nominal",
        help="head law: the break-away spring K_h as in Table 2.1 (nominal), or the stop"
        " law's slope at the rest deflection (tangent) (default: %(default)s)",
    )


def run(args: argparse.Namespace) -> int:
    cfg = load_config(args.config)
    heights = resolve_heights(args, cfg, default=TABLE_HEIGHTS)
    check_new_file(args.plot, overwrite=args.overwrite)
    lin = linear_curve(cfg.model, jnp.asarray(heights), head=args.head)
    cols = {name: np.asarray(getattr(lin, attr)) for name, attr, _ in FIELDS}
    check_finite("--heights" if args.range is None else "--range", heights, *cols.values())
    if args.json:
        emit_json(
            [
                {"height_m": float(h), **{name: float(cols[name][i]) for name in cols}}
                for i, h in enumerate(heights)
            ]
        )
    else:
        print(f"Linearised 2-mass model (Appendix C), {cfg.path}; head law: {args.head}")
        print(preten_line(cfg))
        head = [f"{'height_m':>9}"] + [f"{a + ' ' + u:>13}" for _, a, u in FIELDS]
        print("  ".join(head))
        for i, h in enumerate(heights):
            row = [f"{h:9.3f}"] + [f"{cols[name][i]:13.4g}" for name, _, _ in FIELDS]
            print("  ".join(row))
    if args.plot:
        _plot(args.plot, cfg, heights, cols, args.head)
        if not args.json:
            print(f"wrote {args.plot}")
    return 0


def _plot(path: str, cfg: Config, heights: np.ndarray, cols: dict, head: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    # The curves run over the default grid, widened to take in every chosen height.
    grid = default_heights(cfg)
    lo, hi = min(grid.min(), heights.min()), max(grid.max(), heights.max())
    ys = np.linspace(lo, hi, 300)
    curve = linear_curve(cfg.model, jnp.asarray(ys), head=head)
    panels = (
        ("M_F", "M_F_kg", "effective frame mass $M_F$ (kg)", "Fig. 2.7"),
        ("B_F", "B_F_N_s_m", "effective frame damping $B_F$ (N s/m)", "Fig. 2.8"),
        ("K_F", "K_F_N_m", "effective frame stiffness $K_F$ (N/m)", "Fig. 2.9"),
    )
    fig, axes = plt.subplots(3, 1, figsize=(6.4, 8.0), sharex=True)
    for ax, (attr, name, label, fig_no) in zip(axes, panels):
        ax.plot(ys, np.asarray(getattr(curve, attr)), color="C0")
        ax.plot(heights, cols[name], "o", color="C3", label="chosen heights")
        ax.set_ylabel(label, fontsize=9)
        ax.set_title(fig_no, fontsize=9, loc="right")
        ax.grid(True, alpha=0.3)
    axes[2].set_xlabel("operating control-bar height $y_c$ (m)")
    axes[0].legend(fontsize=8)
    fig.suptitle(f"BS129 linearised frame parameters; {preten_line(cfg)}", fontsize=8)
    fig.tight_layout()
    with atomic_target(path) as tmp:
        fig.savefig(tmp)
    plt.close(fig)
