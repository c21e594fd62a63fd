"""Figures of the studies (matplotlib, imported only when a figure is asked for)."""

import numpy as np

from .._output import atomic_target
from ._chapter2 import Chapter2Result
from ._claims import ADEQUATE_NRMS
from ._results import StudyResult
from ._sensitivity import SensitivityResult


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


_STYLE = {"input": dict(color="0.4", ls=":", lw=1.2)}
_LINES = ("-", "--", "-.", (0, (5, 1, 1, 1, 1, 1)))


def _save(fig, path, dpi=80):
    fig.tight_layout()
    with atomic_target(path) as tmp:
        fig.savefig(tmp, dpi=dpi)
    _plt().close(fig)


def plot_chapter2(res: Chapter2Result, folder, *, show_s: float = 4.0) -> list[str]:
    """Write the Chapter 2 figures (PNG) into `folder`; returns their file names."""
    import os

    figures = [
        (lambda: _model_comparison(res), "fig2_10-15_model_comparison.png"),
        (lambda: _adequacy(res), "linear_adequacy.png"),
        *[(lambda k=k, t=t: _pair(res, k, t, show_s), fname) for k, t, fname in _PAIRS],
    ]
    for make, fname in figures:  # one figure open at a time
        _save(make(), os.path.join(folder, fname))
    return [fname for _, fname in figures]


_PAIRS = (
    (
        "stops",
        "Figs. 2.16-2.17: head suspension with stops against a linear one (1 Hz, 10 cm)",
        "fig2_16-17_stops.png",
    ),
    (
        "head_friction",
        "Figs. 2.18-2.19: head-suspension Coulomb friction (linear suspension)",
        "fig2_18-19_head_friction.png",
    ),
    (
        "base_friction",
        "Figs. 2.20-2.21: base-pivot Coulomb friction (linear suspension)",
        "fig2_20-21_base_friction.png",
    ),
    (
        "baseline",
        "Figs. 2.22-2.23: all baseline nonlinearities (stops, 10 N, 1 Nm)",
        "fig2_22-23_baseline.png",
    ),
)


def _model_comparison(res: Chapter2Result):
    """Figs. 2.10-2.15: head trajectories, nonlinear against linear."""
    plt = _plt()
    mc = res.traces["model_comparison"]
    ts, cur = mc["ts"], mc["curves"]
    sel = ts <= res.settings["window"]
    fig, axes = plt.subplots(3, 2, figsize=(10, 8.5))
    for ax, (case, c) in zip(axes.T.ravel(), cur.items()):
        ax.plot(ts[sel], 100 * c["linear"]["ram_m"][sel], label="wire input", **_STYLE["input"])
        ax.plot(ts[sel], 100 * c["linear"]["head_m"][sel], "-", lw=1.2, label="linear 2-mass model")
        ax.plot(
            ts[sel],
            100 * c["geometry"]["head_m"][sel],
            "--",
            lw=1.2,
            label="nonlinear, geometry only",
        )
        ax.plot(
            ts[sel],
            100 * c["full"]["head_m"][sel],
            "-.",
            lw=1.0,
            label="nonlinear, stops + friction",
        )
        ax.set_title(case, fontsize=10)
        ax.set_ylabel("head displacement (cm)")
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("time (s)")
    axes[-1, 1].set_xlabel("time (s)")
    axes[0, 0].legend(fontsize=7, loc="lower left")
    fig.suptitle("Figs. 2.10-2.15: nonlinear against linear model (head trajectory)")
    return fig


def _adequacy(res: Chapter2Result):
    """The adequacy threshold: head NRMS against the 1 Hz amplitude."""
    plt = _plt()
    sw = res.tables["adequacy_sweep"]
    a = np.array([r["amplitude_m"] for r in sw]) * 100
    fig, ax = plt.subplots(figsize=(6.5, 4))
    for col, lab, ls in (
        ("nrms_head_geometry_window", f"geometry only, first {res.settings['window']:g} s", "-"),
        ("nrms_head_full_window", f"stops + friction, first {res.settings['window']:g} s", "--"),
        ("nrms_head_geometry_late", "geometry only, 1-10 s", ":"),
    ):
        ax.plot(a, [r[col] for r in sw], ls, marker="o", ms=3, label=lab)
    ax.axhline(ADEQUATE_NRMS, color="k", lw=0.8)
    ax.set_yscale("log")
    ax.set_xlabel("wire amplitude at 1 Hz (cm)")
    ax.set_ylabel("NRMS head difference, nonlinear vs linear")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, which="both")
    ax.set_title("Where the linear model stops being adequate", fontsize=10)
    return fig


def _pair(res: Chapter2Result, key: str, title: str, show_s: float):
    """Head displacement and contact force of one study's curves."""
    plt = _plt()
    tr = res.traces[key]
    ts, cur = tr["ts"], tr["curves"]
    sel = ts <= show_s
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 6.5), sharex=True)
    first = next(iter(cur.values()))
    a1.plot(
        ts[sel], 100 * first["ram_m"][sel], label="wire input (displacement)", **_STYLE["input"]
    )
    for (lab, c), ls in zip(cur.items(), _LINES):
        a1.plot(ts[sel], 100 * c["head_m"][sel], ls=ls, lw=1.1, label=lab)
        a2.plot(ts[sel], c["contact_force_N"][sel], ls=ls, lw=1.0, label=lab)
    a1.set_ylabel("head displacement (cm)")
    a2.set_ylabel("contact force (N)")
    a2.set_xlabel("time (s)")
    a1.legend(fontsize=8, loc="lower left")
    for ax in (a1, a2):
        ax.grid(alpha=0.3)
    a1.set_title(title, fontsize=10)
    return fig


def plot_sensitivity(res: SensitivityResult, path, *, top: int = 12) -> None:
    """Heat maps of the elasticities (parameters by frequency), one panel per metric,
    parameters ordered by their ranking for each metric."""
    plt = _plt()
    fig, axes = plt.subplots(2, 2, figsize=(12, 9))
    for ax, m in zip(axes.ravel(), res.metrics):
        rank = [r["parameter"] for r in res.ranking(m)][:top]
        idx = [res.keys.index(k) for k in rank]
        E = res.elasticity[m][:, idx].T
        lim = np.nanmax(np.abs(E)) if np.any(np.isfinite(E)) else 1.0
        im = ax.imshow(
            E,
            aspect="auto",
            cmap="RdBu_r",
            vmin=-lim,
            vmax=lim,
            extent=(-0.5, len(res.frequencies) - 0.5, len(idx) - 0.5, -0.5),
        )
        ax.set_yticks(range(len(idx)), rank, fontsize=7)
        step = max(1, len(res.frequencies) // 9)
        ticks = list(range(0, len(res.frequencies), step))
        ax.set_xticks(ticks, [f"{res.frequencies[i]:g}" for i in ticks], fontsize=7)
        ax.set_xlabel("frequency (Hz)", fontsize=8)
        ax.set_title(f"d ln({m}) / d ln(p)", fontsize=9)
        fig.colorbar(im, ax=ax, shrink=0.8)
    _save(fig, path)


def plot_grid(
    res: StudyResult,
    path,
    *,
    metrics=(
        "loss_of_contact_fraction",
        "contact_force_peak_N",
        "contact_force_std_N",
        "separation_max_m",
        "frame_peak_m",
        "suspension_force_peak_N",
    ),
) -> None:
    """Each metric against frequency, one line per parameter set and amplitude."""
    plt = _plt()
    fig, axes = plt.subplots(2, 3, figsize=(13, 7))
    cols = res.columns
    groups: dict[tuple, list[int]] = {}
    for i in range(len(res)):
        key = tuple(float(cols[k][i]) for k in res.param_keys) + (float(cols["amplitude_m"][i]),)
        groups.setdefault(key, []).append(i)
    for ax, m in zip(axes.ravel(), metrics):
        for key, idx in list(groups.items())[:12]:
            idx = sorted(idx, key=lambda i: cols["frequency_hz"][i])
            lab = (
                ", ".join(f"{k}={v:g}" for k, v in zip(res.param_keys, key))
                + f", {key[-1] * 100:g} cm"
            )
            ax.plot(cols["frequency_hz"][idx], cols[m][idx], marker="o", ms=3, label=lab)
        ax.set_title(m, fontsize=9)
        ax.set_xlabel("frequency (Hz)", fontsize=8)
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=6)
    _save(fig, path)
