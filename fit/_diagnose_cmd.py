"""`python -m fit diagnose`: the sim-to-real gap report (docs/diagnose.md)."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from pantojax import (
    InputError,
    atomic_write,
    check_output_dir,
    load_config,
    load_dataset,
    made_dirs,
    remove_empty,
)

from . import _alias
from . import _diagnose as D
from ._checks import check_dataset
from ._effects import NAMES
from ._job import add_common_options
from ._spec import parse_fit_spec

HELP = (
    "Sim-to-real gap diagnosis: fit the baseline (or read --fitted), break the residual down"
    " by run, channel, harmonic and phase of the cycle against a noise floor, rank a catalogue"
    " of unmodelled effects by a score test at the fitted model, refit the leading ones and"
    " judge them on held-out runs. Writes report.md, diagnosis.json and figures to --out."
)


def build(p: argparse.ArgumentParser) -> None:
    add_common_options(p, "report folder")
    p.add_argument(
        "--fitted", metavar="FILE", help="read the baseline from a fitted.json instead of fitting"
    )
    p.add_argument(
        "--only",
        metavar="NAMES",
        help="comma-separated candidate names to consider (default: the whole catalogue)",
    )
    p.add_argument("--no-figures", action="store_true", help="skip the figures (faster)")
    p.add_argument("--json", action="store_true", help="print the JSON document only")
    p.add_argument("--quiet", action="store_true", help="no progress lines")


def _check_out(args, spec, cfg_path) -> Path:
    if args.out is not None:
        check_output_dir(args.out, what="--out", overwrite=args.overwrite)
        return Path(args.out)
    check_output_dir(spec.output, what=f"{cfg_path}: fit.output", overwrite=True)
    stem = Path(spec.output) / "diagnose"
    d, i = stem, 2
    while d.exists():
        d = Path(f"{stem}-{i}")
        i += 1
    return d


def clean(x):
    """JSON-safe copy: numpy scalars to Python, non-finite floats to None."""
    if isinstance(x, dict):
        return {str(k): clean(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [clean(v) for v in x]
    if isinstance(x, np.ndarray):
        return clean(x.tolist())
    if isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def run(args) -> int:
    log = (lambda m: None) if args.quiet else (lambda m: print(m, file=sys.stderr, flush=True))
    cfg = load_config(args.config)
    opts = D.parse_options(cfg)
    spec = parse_fit_spec(cfg, dataset_override=args.data)
    if args.fitted is not None and not Path(args.fitted).is_file():
        raise InputError("no such file (expected a fitted.json)", where=args.fitted)
    if args.fitted is not None:
        D.fitted_values(args.fitted, spec)  # checked before any work
    outdir = _check_out(args, spec, cfg.path)
    only = None
    if args.only:
        names = [n.strip() for n in args.only.split(",") if n.strip()]
        bad = [n for n in names if n not in NAMES]
        if bad or not names:
            raise InputError(
                f"unknown candidate {bad[0] if bad else args.only!r} (expected names from:"
                f" {', '.join(NAMES)})",
                where="--only",
            )
        only = names
    ds = load_dataset(spec.dataset)
    check_dataset(cfg, spec, ds, lambda m: print(m, file=sys.stderr, flush=True))
    kind = "SYNTHETIC" if ds.synthetic else "measured/digitised"
    log(f"dataset {ds.name} ({kind}, {len(ds.runs)} runs) -> report in {outdir}")
    doc = D.diagnose(cfg, spec, ds, fitted=args.fitted, log=log, opts=opts, only=only)
    arrays = doc.pop("_arrays")
    made = made_dirs(outdir)
    try:
        if not args.no_figures:
            doc["figures"] = figures(outdir, doc, arrays)
        doc = clean(doc)
        atomic_write(outdir / "diagnosis.json", json.dumps(doc, indent=2, allow_nan=False) + "\n")
        atomic_write(outdir / "report.md", report_md(doc))
    finally:
        remove_empty(made)
    if args.json:
        json.dump(doc, sys.stdout, indent=2, allow_nan=False)
        sys.stdout.write("\n")
    else:
        print(summary(doc))
        print(f"\nwrote {outdir / 'report.md'} and diagnosis.json ({doc['wall_time_s']:.0f} s)")
    return 0


# --------------------------------------------------------------------------------------------
# Report


def _f(x, fmt=".3g"):
    if x is None:
        return "-"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, int | float):
        return format(x, fmt)
    return str(x)


VERDICT_TEXT = {
    "explained": "the gap is explained by {chosen}",
    "unexplained": "there is a gap that no catalogued effect accounts for",
    "no_significant_gap": "the residual is consistent with measurement noise",
}


def verdict_text(doc) -> str:
    """The verdict in words; for `unexplained`, how far the effects added one after another
    (or, with none, the best valid refit) got; a baseline that ended at its bounds or
    ill-conditioned is said first."""
    v = doc["verdict"]
    text = VERDICT_TEXT[v].format(chosen=" + ".join(doc["chosen"]))
    if v == "unexplained":
        need = doc["thresholds"]["explained_fraction"]
        effects = doc.get("effects") or []
        part = [e for e in doc["ranking"] if e.get("refitted") and e.get("valid")
                and (e.get("explained_fraction") or 0.0) > 0.0]
        if effects:
            names = " + ".join(e["effect"] for e in effects)
            text += (
                f" in full: {names}, added one after another, remove"
                f" {100 * effects[-1]['explained_fraction']:.0f} % of the excess held-out power"
                f" ({100 * need:.0f} % needed); the rest may be an effect outside the catalogue"
            )
        elif part:
            best = max(part, key=lambda e: e["explained_fraction"])
            text += (
                f" in full: the best, {best['effect']}, removes"
                f" {100 * best['explained_fraction']:.0f} % of the excess held-out power"
                f" ({100 * need:.0f} % needed); the rest may be a second effect or one outside"
                " the catalogue"
            )
    ev_max = (doc.get("thresholds") or {}).get("alias_evidence", _alias.ALIAS_EVIDENCE)
    for e in doc.get("effects") or []:
        text += _alias.alias_sentence(e, ev_max)
    b = doc.get("baseline") or {}
    if b.get("at_bounds") or b.get("ill_conditioned"):
        how = (f"ended at the bounds of {', '.join(b['at_bounds'])}" if b.get("at_bounds")
               else "is ill-conditioned")
        text = (
            f"the baseline fit {how}: the lumped model misses the fit band by"
            f" {b['gap_fit_runs']:.3f} (relative gap on the fitted runs); " + text
        )
    return text


def summary(doc) -> str:
    v = doc["verdict"]
    lines = [f"verdict: {v} - " + verdict_text(doc)]
    if doc["heldout_gap_before"] is not None:
        lines.append(
            f"held-out gap (runs {', '.join(doc['heldout']['runs'])}): "
            f"{doc['heldout_gap_before']:.4f} -> {doc['heldout_gap_after']:.4f}"
            f" (noise floor {_f(doc['heldout']['noise_floor_gap'], '.4f')})"
        )
    lines.append("")
    lines.append(f"{'effect':<18} {'score':>9} {'signif.':>8} {'gap after':>10} {'explained':>10}")
    for e in doc["ranking"]:
        lines.append(
            f"{e['effect']:<18} {e['score']:>9.1f} {_f(e['significant']):>8}"
            f" {_f(e['heldout_gap_after'], '.4f'):>10} {_f(e.get('explained_fraction'), '.2f'):>10}"
        )
    if doc["where"]:
        lines.append("")
        lines.append("largest gaps above noise (run, channel: gap / noise floor, dominant part):")
        for w in [w for w in doc["where"] if w.get("kind") != "artefact"][:8]:
            lines.append(
                f"  {w['run']} ({w['frequency_hz']:g} Hz) {w['channel']}: {w['gap']:.3f} /"
                f" {w['noise_floor']:.3f}, {w['dominant']}"
            )
        for w in [w for w in doc["where"] if w.get("kind") == "artefact"]:
            at = f"{w['frequency_hz']:g} Hz" if w.get("frequency_hz") else f"run {w['run']}"
            lines.append(
                f"  measurement artefact (removed): {w['what']} in {w['channel']}, {at},"
                f" {w['amplitude_m'] * 1e6:.1f} um"
            )
    return "\n".join(lines)


def report_md(doc) -> str:
    v = doc["verdict"]
    th = doc["thresholds"]
    L = [f"# Sim-to-real gap diagnosis: {doc['dataset']['name']}", ""]
    if doc["dataset"]["synthetic"]:
        L += ["**This dataset is SYNTHETIC** (its manifest says so): not measurements.", ""]
    L += [
        f"Config `{doc['config']}`, dataset `{doc['dataset']['path']}`.",
        "",
        f"**Verdict: `{v}`** - " + verdict_text(doc) + ".",
        "",
    ]
    if doc["heldout_gap_before"] is not None:
        L += [
            f"Held-out gap (relative: residual RMS over signal RMS, runs"
            f" {', '.join(doc['heldout']['runs'])}): **{doc['heldout_gap_before']:.4f}** before,"
            f" **{doc['heldout_gap_after']:.4f}** after; the noise alone would give"
            f" {_f(doc['heldout']['noise_floor_gap'], '.4f')}.",
            "",
        ]
    b = doc["baseline"]
    L += [
        "## Baseline",
        "",
        f"{b['source']} ({b['iterations']} iterations); fitted on {', '.join(b['fit_runs'])};"
        f" held out of the fit: {', '.join(b['heldout_runs']) or 'none'}.",
        "",
        "| parameter | value |",
        "| --- | --- |",
    ]
    L += [f"| {k} | {val:.6g} |" for k, val in b["parameters"].items()]
    L += ["", f"Gap over all runs: {b['gap_all_runs']:.4f}. By band:", ""]
    L += _band_table(b["by_band_all_runs"])
    L += [
        "",
        "## Where: the gap by run, channel, harmonic and phase",
        "",
        "Gap = residual RMS / signal RMS; floor = the noise model's RMS (white sensor noise plus"
        " the ram sensor's noise pushed through the fitted model) over signal RMS; excess ="
        " sqrt(gap^2 - floor^2). LB p: Ljung-Box on the whitened residual left after the"
        " baseline's parameters and each window's initial conditions are projected out; xc p:"
        " its correlation with the ram. 'model error' = either fails at the Bonferroni level"
        f" {th['alpha_noise']} / {doc['noise']['run_channels']}.",
        "",
    ]
    if "figures" in doc:
        L += ["![gap map](gap_map.png)", "", "![harmonics](harmonics.png)", ""]
    L += [
        "| run | Hz | role | channel | gap | floor | excess | sub f/2 | fund. f | higher"
        " | broadband | LB p | xc p | model error |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for e in doc["gap_map"]:
        c = e["components"]
        L.append(
            f"| {e['run']} | {e['frequency_hz']:g} | {e['role']} | {e['channel']} |"
            f" {e['gap']:.4f} | {e['noise_floor']:.4f} | {e['excess_gap']:.4f} |"
            f" {c['subharmonic']:.2f} | {c['fundamental']:.2f} | {c['higher_harmonics']:.2f} |"
            f" {c['broadband']:.2f} | {e['ljung_box']['p']:.2g} | {e['ram_xcorr']['p']:.2g} |"
            f" {'**yes**' if e['model_error'] else 'no'} |"
        )
    L += [
        "",
        "Harmonic columns: share of the residual's power at f/2 and 3f/2 (subharmonic), f, 2f-4f,"
        " and what is left (broadband), from a least-squares fit in each window.",
        "",
        "Phase of the cycle (head relative displacement, data and model, against a threshold of"
        " 4 noise sigma or 0.2 mm below rest): share of each run-channel's residual power",
        "",
        "| run | channel | on stops | broken away | contact mismatch |",
        "| --- | --- | --- | --- | --- |",
    ]
    for e in doc["gap_map"]:
        ph = e.get("phase")
        if not ph:
            continue
        L.append(
            f"| {e['run']} | {e['channel']} | {ph['on_stops']['share']:.2f} |"
            f" {ph['broken_away']['share']:.2f} | {ph['contact_mismatch']['share']:.2f} |"
        )
    L += [
        "",
        "## Which: catalogue ranking",
        "",
        f"Score test at the fitted baseline, {doc['scores']['n_columns']} columns (mode grid"
        f" {', '.join(f'{g:g}' for g in doc['scores']['mode_grid_hz'])} Hz); significant ="
        f" p below {th['alpha']} / {doc['scores']['n_columns']} (one-sided for masses, dampers"
        f" and lags). Up to {th['top_k']} significant candidates are refitted with the baseline"
        f" parameters on runs {', '.join(doc['heldout']['training_runs'])} and judged on"
        f" {', '.join(doc['heldout']['runs'])}.",
        "",
    ]
    if "figures" in doc:
        L += ["![scores](scores.png)", ""]
    L += [
        "| effect | score | p | significant | best grid Hz | one-step | held-out gap before"
        " | after | explained | penalised improvement | fitted |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for e in doc["ranking"]:
        os_ = e["one_step"]
        fitted = ", ".join(
            f"{k} = {val['value']:.4g} {val['unit']}" for k, val in (e.get("fitted") or {}).items()
        )
        L.append(
            f"| {e['effect']} | {e['score']:.1f} | {e['p_value']:.2g} | {_f(e['significant'])}"
            f" | {_f(e['best_grid_hz'], 'g')} | {os_['name']} = {os_['value']:.3g} {os_['unit']}"
            f" | {_f(e['heldout_gap_before'], '.4f')} | {_f(e['heldout_gap_after'], '.4f')}"
            f" | {_f(e.get('explained_fraction'), '.2f')}"
            f" | {_f(e.get('penalised_improvement'), '.0f')} | {fitted or '-'} |"
        )
    if doc.get("effects"):
        L += [
            "",
            "### Effects added one after another",
            "",
            "Each step re-runs the score test at the model with the effects before it and"
            " refits the leading candidates jointly with them; an effect is added while the"
            " held-out runs confirm it (docs/diagnose.md).",
            "",
            "| step | effect | share of the excess | explained (all so far) | held-out gap after"
            " | fitted |",
            "| --- | --- | --- | --- | --- | --- |",
        ]
        for e in doc["effects"]:
            fitted = "; ".join(
                f"{k} = {val['value']:.4g} {val['unit']}"
                for leaves in e["fitted"].values() for k, val in leaves.items()
            )
            L.append(
                f"| {e['step']} | {e['effect']} | {e['share_of_excess']:.2f}"
                f" | {e['explained_fraction']:.2f} | {e['heldout_gap_after']:.4f} | {fitted} |"
            )
    L += ["", "## How far: the held-out gap before and after", ""]
    h = doc["heldout"]
    if h["by_band_before"] is None:
        L += ["No refit was needed (no significant gap).", ""]
    else:
        L += ["Before (baseline refitted on the training runs):", ""]
        L += _band_table(h["by_band_before"])
        if h["by_band_after"] is not None:
            names = ", ".join(e["effect"] for e in doc.get("effects") or [])
            L += ["", f"After (with {names}):", ""]
            L += _band_table(h["by_band_after"])
        L += ["", "| run | channel | gap before | gap after |", "| --- | --- | --- | --- |"]
        for rid, d in h["per_run_before"].items():
            for c, s in d.items():
                after = (h["per_run_after"] or {}).get(rid, {}).get(c, {}).get("gap")
                L.append(f"| {rid} | {c} | {s['gap']:.4f} | {_f(after, '.4f')} |")
        if "figures" in doc:
            L += ["", "![before and after](before_after.png)", ""]
    L += [
        "",
        "## Thresholds",
        "",
        "| name | value | meaning |",
        "| --- | --- | --- |",
    ]
    meaning = {
        "alpha": "family-wise level of the score tests (Bonferroni over columns)",
        "alpha_noise": "family-wise level of the noise tests (Bonferroni over run-channels)",
        "ljung_box_lags": "Ljung-Box lags per window",
        "top_k": "significant candidates refitted",
        "explained_fraction": "share of the excess held-out residual power the best candidate"
        " must remove for 'explained'",
        "min_excess_fraction": "excess power (over the noise model) the held-out runs must carry"
        " for a refit to be judged",
        "refit_iterations": "Levenberg-Marquardt iterations per refit",
        "burn_in_s": "unscored lead of each window (s), for unobserved states to settle",
        "grid_ratio": "spacing of the mode-frequency grid",
        "noise_difference_order": "difference order of the noise estimator",
        "noise_realisations": "Monte Carlo realisations of the ram noise",
        "test_hz": "held-out runs of the refit comparison (default: every second held-out run)",
    }
    for k, val in th.items():
        L.append(f"| {k} | {_f(val, 'g')} | {meaning.get(k, '')} |")
    L += ["", "Every field of diagnosis.json is described in docs/diagnose.md.", ""]
    return "\n".join(L)


def _band_table(bands):
    if not bands:
        return ["(none)"]
    chans = [c for c in next(iter(bands.values())) if c not in ("runs", "all")]
    L = [
        "| band | runs | all | " + " | ".join(chans) + " |",
        "| --- | --- | --- | " + " | ".join("---" for _ in chans) + " |",
    ]
    for b, row in bands.items():
        L.append(
            f"| {b} | {', '.join(row['runs'])} | {row['all']:.4f} | "
            + " | ".join(f"{row[c]:.4f}" for c in chans)
            + " |"
        )
    return L


# --------------------------------------------------------------------------------------------
# Figures


def figures(outdir: Path, doc, arrays) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []
    gm = doc["gap_map"]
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
    fig.tight_layout()
    fig.savefig(outdir / "gap_map.png", dpi=80)
    plt.close(fig)
    written.append("gap_map.png")
    # harmonics: stacked shares per run, per channel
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
    fig.tight_layout()
    fig.savefig(outdir / "harmonics.png", dpi=80)
    plt.close(fig)
    written.append("harmonics.png")
    # scores
    cols = doc["scores"]["columns"]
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
    fig.tight_layout()
    fig.savefig(outdir / "scores.png", dpi=80)
    plt.close(fig)
    written.append("scores.png")
    before, after, W = arrays["before"], arrays["after"], arrays["W_test"]
    if before is not None and W is not None:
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
        fig.tight_layout()
        fig.savefig(outdir / "before_after.png", dpi=80)
        plt.close(fig)
        written.append("before_after.png")
    return written
