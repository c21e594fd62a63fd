"""The diagnosis figures."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def _save(fig, outdir: Path, name: str) -> str:
    import matplotlib.pyplot as plt

    fig.tight_layout()
    fig.savefig(outdir / name, dpi=80)
    plt.close(fig)
    return name


def _gap_map(outdir: Path, gm) -> str:
    """Excess gap by frequency and channel; gap against noise floor."""
    import matplotlib.pyplot as plt

    chans = sorted({e["channel"] for e in gm})
    runs = sorted({(e["frequency_hz"], e["run"]) for e in gm})
    # gap map: frequency x channel
    fig, axs = plt.subplots(1, 2, figsize=(10, 3.8), gridspec_kw={"width_ratios": [1.2, 2]})
    M = np.full((len(chans), len(runs)), np.nan)
    for e in gm:
        M[chans.index(e["channel"]), runs.index((e["frequency_hz"], e["run"]))] = max(
            e["excess_gap"], 1e-4
        )
    im = axs[0].imshow(np.log10(M), aspect="auto", cmap="viridis")
    axs[0].set_yticks(range(len(chans)), chans)
    axs[0].set_xticks(range(len(runs)), [f"{f:g}" for f, _ in runs], fontsize=7)
    axs[0].set_xlabel("excitation (Hz)")
    axs[0].set_title("log10 excess gap")
    fig.colorbar(im, ax=axs[0])
    for c, col in zip(chans, ("C0", "C1", "C2")):
        es = sorted((e for e in gm if e["channel"] == c), key=lambda e: e["frequency_hz"])
        f = [e["frequency_hz"] for e in es]
        axs[1].semilogy(f, [e["gap"] for e in es], "o-", color=col, label=f"{c} gap")
        axs[1].semilogy(f, [e["noise_floor"] for e in es], ":", color=col, label=f"{c} floor")
        bad = [e for e in es if e["model_error"]]
        axs[1].plot([e["frequency_hz"] for e in bad], [e["gap"] for e in bad], "x", color="k")
    axs[1].set_xlabel("excitation (Hz)")
    axs[1].set_ylabel("relative gap")
    axs[1].legend(fontsize=7)
    axs[1].set_title("gap and noise floor (x: model error)")
    return _save(fig, outdir, "gap_map.png")


def _harmonics(outdir: Path, gm) -> str:
    """Stacked shares of the gap per run, per channel."""
    import matplotlib.pyplot as plt

    chans = sorted({e["channel"] for e in gm})
    fig, axs = plt.subplots(len(chans), 1, figsize=(8, 2.6 * len(chans)), squeeze=False)
    parts = ("subharmonic", "fundamental", "higher_harmonics", "broadband")
    for ax, c in zip(axs[:, 0], chans):
        es = sorted((e for e in gm if e["channel"] == c), key=lambda e: e["frequency_hz"])
        bottom = np.zeros(len(es))
        for p in parts:
            v = np.array([e["components"][p] for e in es]) * np.array([e["gap"] for e in es])
            ax.bar(range(len(es)), v, bottom=bottom, label=p)
            bottom += v
        ax.set_xticks(range(len(es)), [f"{e['run']}" for e in es], fontsize=7)
        ax.set_ylabel(f"{c}\ngap (by share)")
    axs[0, 0].legend(fontsize=7, ncol=4)
    return _save(fig, outdir, "harmonics.png")


def _scores(outdir: Path, cols) -> str:
    """Every column's score against the Bonferroni critical value."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 3.5))
    names = sorted({c["effect"] for c in cols}, key=lambda n: [c["effect"] for c in cols].index(n))
    for i, n in enumerate(names):
        cs = [c for c in cols if c["effect"] == n]
        ax.semilogy([i] * len(cs), [max(c["score"], 1e-2) for c in cs], "o", ms=4)
    crit = min(c["critical"] for c in cols) if cols else 1.0
    ax.axhline(crit, color="k", ls="--", lw=1, label="Bonferroni critical score")
    ax.set_xticks(range(len(names)), names, rotation=30, ha="right", fontsize=8)
    ax.set_ylabel("score (chi2_1)")
    ax.legend(fontsize=8)
    return _save(fig, outdir, "scores.png")


def _before_after(outdir: Path, before, after, W) -> str:
    """Held-out gap per run before and after; one window of the worst run."""
    import matplotlib.pyplot as plt

    per_b = before.per_run
    per_a = after.per_run if after is not None else None
    fig, axs = plt.subplots(1, 2, figsize=(10, 3.6))
    rids = list(per_b)
    for c, col in zip(W.channels, ("C0", "C1")):
        axs[0].plot(rids, [per_b[r][c]["gap"] for r in rids], "o-", color=col, label=f"{c}")
        if per_a is not None:
            axs[0].plot(rids, [per_a[r][c]["gap"] for r in rids], "s--", color=col,
                        label=f"{c} after")
    axs[0].set_yscale("log")
    axs[0].set_ylabel("held-out relative gap")
    axs[0].legend(fontsize=7)
    # one window of the worst held-out run: data, before, after
    worst = max(rids, key=lambda r: max(per_b[r][c]["gap"] for c in W.channels))
    ri = W.run_ids.index(worst)
    k = int(np.flatnonzero(W.run == ri)[-1])
    ci = W.channels.index("frame_m") if "frame_m" in W.channels else 0
    m = W.mask[k, ci] > 0
    t = W.t[k][m] - W.t[k][0]
    axs[1].plot(t, W.target[k, ci][m] * 1e3, "k-", lw=1, label="data")
    axs[1].plot(t, before.model_ch[W.channels[ci]][k][m] * 1e3, "r--", lw=1, label="before")
    if after is not None:
        axs[1].plot(t, after.model_ch[W.channels[ci]][k][m] * 1e3, "b:", lw=1.5,
                    label="after")
    axs[1].set_xlabel("time in window (s)")
    axs[1].set_ylabel(f"{W.channels[ci]} (mm)")
    axs[1].set_title(f"{worst}")
    axs[1].legend(fontsize=7)
    return _save(fig, outdir, "before_after.png")


def figures(outdir: Path, doc, arrays) -> list[str]:
    """gap_map.png, harmonics.png, scores.png and (after refits) before_after.png."""
    import matplotlib

    matplotlib.use("Agg")

    gm = doc["gap_map"]
    written = [
        _gap_map(outdir, gm),
        _harmonics(outdir, gm),
        _scores(outdir, doc["scores"]["columns"]),
    ]
    before, after, W = arrays["before"], arrays["after"], arrays["W_test"]
    if before is not None and W is not None:
        written.append(_before_after(outdir, before, after, W))
    return written
