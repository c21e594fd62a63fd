"""Results folder: fitted.json, figures like the thesis's Figs 3.8-3.27, a summary table."""

import math
import re
from pathlib import Path

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from pantojax import (
    RamLoad,
    check_output_dir,
    made_dirs,
    make_field,
    simulate_batch,
    trace,
)


def plan_results_dir(parent: Path, stem: str, out: str | None, overwrite: bool, *, where: str):
    """The results folder to write, checked but not yet made: `out` (refused if it is a
    file or holds files, unless `overwrite`), or else a fresh `parent/stem[-N]` that no
    earlier run used. Make it with `make_results_dir` once the work is under way."""
    if out is not None:
        check_output_dir(out, what="--out", overwrite=overwrite)
        return Path(out)
    check_output_dir(parent, what=f"{where}: fit.output", overwrite=True)
    return _fresh(parent, stem)


def _fresh(parent: Path, stem: str) -> Path:
    d, i = parent / stem, 2
    while d.exists():
        d = parent / f"{stem}-{i}"
        i += 1
    return d


def make_results_dir(planned: Path, stem: str | None) -> list:
    """Make the planned folder; returns the folders made (for `remove_empty`). With `stem`
    (a fresh folder was planned), a name taken meanwhile by another run is not reused: the
    next free one is. Returns (folder, folders made)."""
    made = made_dirs(planned.parent)
    if stem is None:
        return planned, made + made_dirs(planned)
    d = planned
    while True:
        try:
            d.mkdir()
            return d, made + [d]
        except FileExistsError:
            d = _fresh(planned.parent, stem)


def free_runs(prob, u, ds, ids, rate_hz: float):
    """Each run simulated over its whole record from its measured first sample, driven by
    the recorded ram (on a common grid): model channels and data, for spectra and figures."""
    runs = [ds.run(r) for r in ids]
    dur = min(r.t_s[-1] - r.t_s[0] for r in runs)
    n = int(dur * rate_hz) + 1
    grid = np.arange(n) / rate_hz
    model, effects = prob.build(jnp.asarray(u))
    data = []
    for r in runs:
        t = r.t_s[0] + grid
        d = {
            c: np.interp(t, r.t_s, _fill(r.channel(c))) for c in ("ram_m", "frame_m", "head_rel_m")
        }
        data.append(d)

    def build(ram, f0, h0):
        ts = jnp.asarray(grid)
        field = make_field(model, RamLoad(trace(ts, ram)), prob.height, effects)
        return field, field.state_from_positions(f0, h0)

    rams = jnp.asarray(np.stack([d["ram_m"] for d in data]))
    f0 = jnp.asarray([d["frame_m"][0] for d in data])
    h0 = jnp.asarray([d["head_rel_m"][0] for d in data])
    # one compiled program, where the vmap run op by op compiled each of its ~50 operations
    fields, y0 = eqx.filter_jit(eqx.filter_vmap(build))(rams, f0, h0)
    sim = simulate_batch(fields, ts=grid, y0=y0, throw=False)
    ch = {k: np.asarray(v) for k, v in sim.channels.items()}
    return grid, data, ch, np.asarray(sim.ok())


def _fill(x):
    ok = np.isfinite(x)
    if ok.all():
        return x
    idx = np.arange(len(x))
    return np.interp(idx, idx[ok], x[ok])


def amplitude_spectrum(x, rate_hz):
    x = np.asarray(x) - np.mean(x)
    w = np.hanning(len(x))
    X = np.fft.rfft(x * w) * 2.0 / np.sum(w)
    return np.fft.rfftfreq(len(x), 1.0 / rate_hz), np.abs(X)


# Fixed margins (fractions of the figure) for each figure kind, where `tight_layout` would
# measure every tick label first: the spectra figures took 0.34 s each with it, 0.18 s
# without (most of a results folder's 35 figures' time)
_MARGINS = {
    "run": dict(left=0.11, right=0.97, top=0.93, bottom=0.09, hspace=0.12),
    "spectra": dict(left=0.11, right=0.97, top=0.92, bottom=0.10, hspace=0.12),
    "gap": dict(left=0.12, right=0.97, top=0.96, bottom=0.13),
}


def _save(fig, outdir: Path, p: Path, kind: str) -> str:
    import matplotlib.pyplot as plt

    fig.subplots_adjust(**_MARGINS[kind])
    fig.savefig(p, dpi=80)
    plt.close(fig)
    return str(p.relative_to(outdir))


_UNSAFE = re.compile(r"[^A-Za-z0-9_.-]")


def figure_stems(ids) -> dict:
    """A file name (stem) for each run id: the id where it can name a file, else its other
    characters replaced by '_' (the dataset format allows any id: 'a/b', 'run 1'), made
    unique without regard to case."""
    out, used = {}, set()
    for rid in ids:
        stem = _UNSAFE.sub("_", str(rid)).strip(".") or "run"
        s, i = stem, 2
        while s.lower() in used:
            s, i = f"{stem}-{i}", i + 1
        used.add(s.lower())
        out[rid] = s
    return out


def _run_figures(outdir: Path, ds, wset, evn, roles, stems) -> list[str]:
    """Data against model on each run's first window."""
    import matplotlib.pyplot as plt

    written = []
    for ri, rid in enumerate(wset.run_ids):
        k = int(np.flatnonzero(wset.run == ri)[0])
        t = wset.t[k] - wset.t[k][0]
        fig, axs = plt.subplots(3, 1, figsize=(7, 6), sharex=True)
        axs[0].plot(t, wset.ram[k] * 1e3, "k-", lw=1)
        axs[0].set_ylabel("ram (mm)")
        for ax, c in zip(axs[1:], ("head_rel_m", "frame_m")):
            if c in wset.channels:
                ci = wset.channels.index(c)
                ax.plot(t, wset.target[k, ci] * 1e3, "k-", lw=1, label="data")
                ax.plot(t, evn.model[c][k] * 1e3, "r--", lw=1, label="model")
            ax.set_ylabel({"head_rel_m": "head rel. (mm)", "frame_m": "frame (mm)"}[c])
        # the legend on the first channel fitted (fit.channels may leave head_rel_m out)
        first = 1 if "head_rel_m" in wset.channels else 2
        axs[first].legend(loc="upper right", fontsize=8)
        axs[2].set_xlabel(f"time from {wset.t[k][0]:.2f} s (s)")
        run = ds.run(rid)
        fig.suptitle(f"{rid}: {run.frequency_hz:g} Hz ({roles[rid]}) - data vs model")
        written.append(_save(fig, outdir, outdir / "runs" / f"{stems[rid]}.png", "run"))
    return written


def _spectra_figures(outdir: Path, free, roles, rate_hz, stems) -> list[str]:
    """Frequency content of ram and frame, data against the free-running model."""
    import matplotlib.pyplot as plt

    _, data, model_free, _ = free
    top = min(60.0, rate_hz / 2)  # the band shown; only it is drawn (and scaled to)
    written = []
    for i, rid in enumerate(roles):
        fig, axs = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
        for ax, c, lab in ((axs[0], "ram_m", "ram"), (axs[1], "frame_m", "frame")):
            f, a = amplitude_spectrum(data[i][c], rate_hz)
            shown = f <= top
            ax.semilogy(f[shown], a[shown] * 1e3, "k-", lw=1, label="data")
            if c != "ram_m":
                fm, am = amplitude_spectrum(model_free[c][i], rate_hz)
                shown = fm <= top
                ax.semilogy(fm[shown], am[shown] * 1e3, "r--", lw=1, label="model (free run)")
            ax.set_ylabel(f"{lab} (mm)")
            ax.set_xlim(0, top)
        axs[1].legend(fontsize=8)
        axs[1].set_xlabel("frequency (Hz)")
        fig.suptitle(f"{rid}: frequency content of ram and frame ({roles[rid]})")
        written.append(_save(fig, outdir, outdir / "spectra" / f"{stems[rid]}.png", "spectra"))
    return written


def _gap_figure(outdir: Path, ds, ev) -> str:
    """The relative gap of every run and channel against its frequency."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for role, mk in (("fit", "o"), ("heldout", "s")):
        evn = ev.get(role)
        if evn is None:
            continue
        for c, col in (("frame_m", "C0"), ("head_rel_m", "C1")):
            fs, gs = [], []
            for rid, d in evn.per_run.items():
                if c in d:
                    fs.append(ds.run(rid).frequency_hz)
                    gs.append(d[c]["gap"])
            ax.plot(
                fs,
                gs,
                mk,
                color=col,
                label=f"{c} ({role})",
                mfc="none" if role == "heldout" else col,
            )
    ax.set_xlabel("frequency (Hz)")
    ax.set_ylabel("relative gap (residual RMS / signal RMS)")
    ax.set_yscale("log")
    ax.legend(fontsize=8)
    return _save(fig, outdir, outdir / "residual_by_frequency.png", "gap")


def figures(outdir: Path, *, ds, windows, evaluations, roles, free, rate_hz) -> list[str]:
    """The results folder's figures (file names relative to `outdir`): data against model
    per run, spectra of the free runs, the gap by frequency.

    Arguments:
        windows, evaluations: {"fit": ..., "heldout": ...} window sets and their
            `Evaluation`s (the held-out ones may be None).
        roles: run id -> "fit" or "heldout", in the order of `free`'s runs.
        free: `free_runs` of those runs; rate_hz: their common sample rate.
    """
    import matplotlib

    matplotlib.use("Agg")

    written, stems = [], figure_stems(roles)
    (outdir / "runs").mkdir(exist_ok=True)
    (outdir / "spectra").mkdir(exist_ok=True)
    for role in ("fit", "heldout"):
        if windows[role] is not None:
            written += _run_figures(outdir, ds, windows[role], evaluations[role], roles,
                                    stems)
    written += _spectra_figures(outdir, free, roles, rate_hz, stems)
    written.append(_gap_figure(outdir, ds, evaluations))
    return written


def summary_lines(doc) -> list[str]:
    lines = [
        "",
        f"{'parameter':<8} {'value':>12} {'stderr':>10} {'robust':>10} {'start':>12}  unit",
    ]
    for n, p in doc["parameters"].items():
        flag = "  (weakly identified)" if p["weakly_identified"] else ""
        if p.get("at_bound"):
            flag = f"  (at its {p['at_bound']} bound)"
        v, st = p["value"], p["start"]
        se, sr = (f"{x:.3g}" if x is not None else "-" for x in (p["stderr"], p["stderr_robust"]))
        lines.append(f"{n:<8} {v:>12.5g} {se:>10} {sr:>10} {st:>12.5g}  {p['unit']}{flag}")
    lines.append("")
    lines.append("relative gap (residual RMS / signal RMS) by band:")
    for role in ("fit_gap", "heldout_gap"):
        for b, row in doc[role]["by_band"].items():
            chans = "  ".join(f"{c}={row[c]:.3f}" for c in row if c not in ("runs", "all"))
            lines.append(f"  {role[:-4]:<8} {b:<14} all={row['all']:.3f}  {chans}")
    return lines


def finite(x):
    return None if x is None or not math.isfinite(x) else x
