"""The diagnosis report: verdict text, summary and report.md."""

from __future__ import annotations

from . import alias as _alias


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


def artefact_size(w) -> str:
    """An artefact entry's size; a sensor's offset, one constant in every run, signed."""
    if w["what"] == "sensor offset":
        return f"{w['offset_m'] * 1e6:+.1f} um"
    return f"{w['amplitude_m'] * 1e6:.1f} um"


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
    gone = [e["effect"] for e in doc.get("left_out") or []]
    if gone:
        text += (f"; {', '.join(gone)} left out, redundant beside the effects chosen after"
                 f" {'it' if len(gone) == 1 else 'them'}")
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
            if w["what"] == "sensor offset":
                at = "all runs"
            lines.append(f"  measurement artefact (removed): {w['what']} in {w['channel']},"
                         f" {at}, {artefact_size(w)}")
    return "\n".join(lines)


def _header_md(doc) -> list[str]:
    """Title, verdict and the held-out gap in one line."""
    v = doc["verdict"]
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
    return L


def _baseline_md(doc) -> list[str]:
    b = doc["baseline"]
    L = [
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
    return L


def _where_md(doc) -> list[str]:
    th = doc["thresholds"]
    L = [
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
    return L


def _which_md(doc) -> list[str]:
    th = doc["thresholds"]
    L = [
        "",
        "## Which: catalogue ranking",
        "",
        f"Score test at the fitted baseline, {doc['scores']['n_columns']} columns (mode grid"
        f" {', '.join(f'{g:g}' for g in doc['scores']['mode_grid_hz'])} Hz); significant ="
        f" p below {th['alpha']} / {doc['scores']['n_columns']} (one-sided for masses, dampers"
        f" and lags). Up to {th['top_k']} significant candidates (and the true stop where it is"
        f" significant: its first-order score understates it) are refitted with the baseline"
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
    return L


def _effects_md(doc) -> list[str]:
    L = []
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
            name = e["effect"] + (f" (together with {e['joint_with']})"
                                  if e.get("joint_with") else "") + (
                f" (in place of {', '.join(e['replaces'])})" if e.get("replaces") else "")
            L.append(
                f"| {e['step']} | {name} | {e['share_of_excess']:.2f}"
                f" | {e['explained_fraction']:.2f} | {_f(e['heldout_gap_after'], '.4f')}"
                f" | {fitted} |"
            )
    for e in doc.get("left_out") or []:
        L += ["", f"{e['effect']} (step {e['step']}) was left out: beside the effects chosen"
              f" after it, it no longer earns its place (penalised held-out evidence"
              f" {e['evidence']:.1f}; held-out gap without it {e['heldout_gap_without']:.4f})."]
    return L


def _how_far_md(doc) -> list[str]:
    L = ["", "## How far: the held-out gap before and after", ""]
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
    return L


_MEANING = {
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


def _thresholds_md(doc) -> list[str]:
    th = doc["thresholds"]
    L = [
        "",
        "## Thresholds",
        "",
        "| name | value | meaning |",
        "| --- | --- | --- |",
    ]
    for k, val in th.items():
        L.append(f"| {k} | {_f(val, 'g')} | {_MEANING.get(k, '')} |")
    return L


def report_md(doc) -> str:
    """report.md: the verdict, then the baseline, where, which, how far, the thresholds."""
    L = _header_md(doc) + _baseline_md(doc) + _where_md(doc) + _which_md(doc)
    L += _effects_md(doc) + _how_far_md(doc) + _thresholds_md(doc)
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
