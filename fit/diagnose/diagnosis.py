"""Sim-to-real gap diagnosis: where the fitted model misses the data, which catalogued effect
explains it, and how far the gap shrinks when that effect is added.

Stages (docs/diagnose.md gives the reasoning and every threshold):

1. Baseline: the configured fit (`fit._run.run_lm`), or a `fitted.json` read back.
2. Where: every run's windows (fitted and held-out; per-window nuisance: start rates and
   offsets of the measured start positions) broken down by run, channel, harmonic of the
   run's excitation (f/2, f, 3f/2, 2f, 3f, 4f) and phase of the cycle (head on its stops,
   broken away, model and data disagreeing about contact), against a noise model (white
   sensor noise plus the ram sensor's noise pushed through the fitted model); the residual
   whitened by it, with the fitted parameters and the nuisance projected out, is tested for
   whiteness (Ljung-Box) and for correlation with the ram.
3. Which: every catalogue column (`fit.diagnose.effects`) is scored at the fitted baseline by a
   score (Lagrange-multiplier) test; no refit. The leading significant candidates are then
   refitted with the baseline parameters on training runs and judged on held-out runs.
4. How far: the held-out gap before and after, by band and channel.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from pantojax import InputError

from .._run import (
    missed_channel_warning,
    prepare,
    window_solver_options,
)
from .._spec import FitSpec
from . import document as _doc
from . import drift as _drift
from . import effects as _effects
from . import noise as _noise
from . import offsets as _sensor_offsets
from . import recorder as _recorder
from .baseline import baseline_fit, fixed_model, refit_baseline
from .noise_model import (
    _noise_rss,
    noise_model,
    remove_drift,
    remove_lines,
    remove_record_drift,
    whiten,
)
from .options import DEFAULTS, DiagnoseOptions
from .refit import _evaluate, _fit_and_judge, _nuisance0, split_test
from .report import artefact_size
from .score import column_stats, project, rank_families, score_candidates
from .stats import estimate_frequency
from .verdict import _entry, decide, sequential
from .where import where_analysis
from .windows import _cut, _skip_start, concat_windows


@dataclasses.dataclass
class _Fitted:
    """The baseline, fitted on the data with mains lines (and drift, if any) removed, and
    evaluated with the noise model on every window."""

    ds: object
    prep: object
    rate: float
    burn: float
    options: object
    freqs: dict
    artefacts: list
    base: object
    W_all: object
    ev_all: object
    recorder: object
    noise: object
    record_drift: list = dataclasses.field(default_factory=list)  # find_drift's entries
    # find_drift's entries of a channel that moved slowly in one run only (settling)
    record_settling: list = dataclasses.field(default_factory=list)


DRIFT_ROUNDS = 2


def _fitted_baseline(cfg, spec: FitSpec, ds, opts, *, fitted, log) -> _Fitted:
    burn = opts.burn_in_s
    options = window_solver_options(spec.window_s + burn)
    freqs = {r.id: estimate_frequency(r) for r in ds.runs}
    # mains lines found on the recorded traces and removed first
    artefacts, ds = remove_lines(ds, spec, freqs, opts)
    # slow drift in the records themselves (what repeats with the drive is not drift) says
    # that the sensors drift. It is not subtracted: a run started from rest settles slowly,
    # which a record cannot tell from drift and the model reproduces (subtracted, it made a
    # false alarm of the model's own 10 s runs). The baseline is fitted up to the sensors'
    # offsets instead, and offsets and drift are read from its residual (below).
    found, _subtracted, examined = remove_record_drift(ds, spec, freqs, opts)
    drift0, alone = _drift.drifting_sensors(found, examined)
    if alone:
        log("slow motion in the records of "
            + ", ".join(f"{e['run']} {e['channel']}" for e in alone)
            + ", in no other run of that sensor: settling, not a drifting sensor")
    if drift0:
        log(f"slow drift (or settling) in {len(drift0)} run-channels of the records: the"
            " baseline is fitted up to the sensors' offsets")
    prep = prepare(spec, ds)
    rate = spec.rate_hz or float(min(r.sample_rate_hz for r in ds.runs))
    W_fit = _cut(spec, ds, prep.fit_ids, rate, burn)
    W_held = _cut(spec, ds, prep.heldout_ids, rate, burn)
    recorder = _recorder.detect_in(ds, W_fit, W_held)
    if recorder is not None and recorder.detected:
        log(f"recorder filter in the ram's noise: power {recorder.top_gain2:.2g} of its"
            f" passband at the top of the band; sensor noise coloured by it"
            + (", the model's responses seen through it" if opts.recorder_response == "auto"
               else ""))
    seen = _seen_through(recorder, freqs, opts)
    W_fit = seen(W_fit)
    # a recorder that drifts has offsets too, which only the model can tell from the rig's
    # mean shift: the baseline is fitted up to them first (found and removed below)
    base = baseline_fit(cfg, prep, W_fit, options, fitted=fitted, log=log,
                        free_offsets=bool(drift0))
    # offsets common to every run of a sensor (its zero): tested at the baseline, or those
    # the fitted file's fit took out
    found_off, base = _sensor_offsets.at_baseline(
        base, dataclasses.replace(prep, W_fit=W_fit, W_held=seen(W_held)), spec,
        fitted=fitted, drifting=bool(drift0), log=log)
    if found_off:
        artefacts = artefacts + found_off
        ds = _noise.clean_dataset(ds, {(r.id, e["channel"]): e["offset_m"]
                                       for r in ds.runs for e in found_off})
        prep = dataclasses.replace(prepare(spec, ds), scale=prep.scale)
        W_fit = seen(_cut(spec, ds, prep.fit_ids, rate, burn))
        W_held = _cut(spec, ds, prep.heldout_ids, rate, burn)
    W_all = concat_windows(W_fit, seen(W_held))
    log(f"nuisance rates and noise model on {W_all.n_windows} windows of {len(ds.runs)} runs ...")
    ev_all = _evaluate(base.prob, base.u, W_all, _nuisance0(W_all, 0), freqs)
    noise = noise_model(base.prob, base.u, ev_all.V, W_all, freqs, rate, opts, ev_all.model,
                        recorder=recorder)
    # drift the records did not show (and, where they drift, the sensors' offsets) at the
    # baseline, removed and the baseline refitted; offsets twice, since a first round at a
    # baseline fitted up to them can leave a little
    for _ in range(DRIFT_ROUNDS if drift0 else 1):
        drift, ds_clean = remove_drift(ds, W_all, ev_all.model, noise, prep.scale, opts,
                                       offsets=bool(drift0))
        if not drift:
            break
        log(f"offsets or drift in {len(drift)} run-channels removed; baseline refitted ...")
        artefacts, ds = _drift.merge_entries(artefacts, drift), ds_clean
        prep = dataclasses.replace(prepare(spec, ds), scale=prep.scale)  # the same units
        W_fit = seen(_cut(spec, ds, prep.fit_ids, rate, burn))
        base = refit_baseline(base, W_fit, spec, log, free_offsets=bool(drift0))
        W_all = concat_windows(W_fit, seen(_cut(spec, ds, prep.heldout_ids, rate, burn)))
        ev_all = _evaluate(base.prob, base.u, W_all, _nuisance0(W_all, 0), freqs)
        noise = noise_model(base.prob, base.u, ev_all.V, W_all, freqs, rate, opts,
                            ev_all.model, recorder=recorder)
    if drift0 or found_off:
        # from here on (score test, refits, held-out gaps) each window is compared up to a
        # constant per channel, for every model alike: the offsets just read (the drift's,
        # or the sensors' zeros) are the baseline's, and at a baseline that misses an
        # effect they hold part of it (the missing effect's mean shift), which no candidate
        # could then win back
        base = dataclasses.replace(base, prob=dataclasses.replace(base.prob, free_offsets=True))
    return _Fitted(ds, prep, rate, burn, options, freqs, artefacts, base, W_all, ev_all,
                   recorder, noise, drift0, alone)


def _seen_through(recorder, freqs, opts):
    """W -> W with the model's response channels seen through the recorder's filter (when
    one was detected and `recorder_response` is auto), else W as it is."""
    if opts.recorder_response != "auto":
        return lambda W: W
    return lambda W: _recorder.through_recorder(W, recorder, freqs)


@dataclasses.dataclass(frozen=True)
class _Scores:
    """The score pass over the catalogue; its projected residual `rt` also feeds the noise
    tests of `where`."""

    model0: object
    grid: tuple
    cands: list
    W_score: object
    rt: np.ndarray
    Et: np.ndarray
    dof: int
    cols: list
    sigma2: float
    ranked: list


def _scores(b: _Fitted, spec: FitSpec, opts, only, log) -> _Scores:
    model0, _ = fixed_model(b.base.prob, b.base.u)
    freqs = b.freqs
    grid = _effects.mode_grid(min(freqs.values()), max(freqs.values()), b.rate,
                              opts.grid_ratio)
    cands = _effects.catalogue(
        model0, height=b.prep.height, grid=grid, fitted_keys=spec.parameters, rate_hz=b.rate
    )
    if only is not None:
        cands = [c for c in cands if c.name in only]
    W_score = _skip_start(b.W_all, opts.score_skip_fraction)
    r, A, B, E, ok, col_meta = score_candidates(cands, b.base.prob, b.base.u, b.ev_all.V,
                                                W_score, log)
    if not np.all(ok):
        bad = sorted({b.W_all.run_ids[b.W_all.run[k]] for k in np.flatnonzero(~ok)})
        raise InputError(
            f"the fitted model could not be simulated in {int(np.sum(~ok))} windows (runs"
            f" {', '.join(bad)})",
            where=str(b.ds.root or b.ds.name),
        )
    rw, Aw, Bw, Ew = whiten(W_score, b.noise, r, A, B, E)
    rt, Et, dof = project(rw, Aw, Bw, Ew, int(W_score.mask.sum()))
    cols, sigma2 = column_stats(rt, Et, dof, col_meta, opts.alpha)
    return _Scores(model0, grid, cands, W_score, rt, Et, dof, cols, sigma2,
                   rank_families(cols, cands))


@dataclasses.dataclass(frozen=True)
class _Refits:
    """The refits on the training runs, judged on the test runs, one effect after another
    (`before` None when nothing was refitted)."""

    train_ids: tuple
    test_ids: tuple
    W_test: object
    before: object = None
    noise_rss_test: float | None = None
    steps: list = dataclasses.field(default_factory=list)
    effects: list = dataclasses.field(default_factory=list)
    final: object = None
    pairs: list = dataclasses.field(default_factory=list)  # per step: the pairs' entries
    # chosen effects that those chosen after them made redundant (`pruning.pruned`)
    left_out: list = dataclasses.field(default_factory=list)


def _refits(b: _Fitted, sc: _Scores, spec: FitSpec, opts, *, run: bool, log) -> _Refits:
    ds, freqs = b.ds, b.freqs
    train_ids, test_ids = split_test(b.prep, ds, opts)
    seen = _seen_through(b.recorder, freqs, opts)
    W_train = seen(_cut(spec, ds, train_ids, b.rate, b.burn))
    W_test = seen(_cut(spec, ds, test_ids, b.rate, b.burn))
    if not run:
        return _Refits(train_ids, test_ids, W_test)
    log(f"refits on {len(train_ids)} runs, judged on held-out {', '.join(test_ids)} ...")
    before = _fit_and_judge(
        "baseline",
        b.base.prob,
        np.asarray([b.base.values[k] for k in spec.parameters]),
        W_train=W_train,
        W_test=W_test,
        spec=spec,
        iterations=opts.refit_iterations,
        ds=ds,
        log=log,
        freqs=freqs,
    )
    noise_test = noise_model(
        before.prob, before.u, before.V, W_test, freqs, b.rate, opts, before.model_ch,
        recorder=b.recorder,
    )
    noise_rss_test = _noise_rss(W_test, noise_test)
    ctx = dict(
        model0=sc.model0, spec=spec, prep=b.prep, W_train=W_train, W_test=W_test,
        W_all=b.W_all, noise=b.noise, ds=ds, opts=opts, options=b.options, freqs=freqs,
        base_values=b.base.values, free_offsets=b.base.prob.free_offsets,
    )
    steps, pairs, effects, final, left_out = sequential(ctx, sc.ranked, sc.Et, sc.cands,
                                                        before, noise_rss_test, log)
    return _Refits(train_ids, test_ids, W_test, before, noise_rss_test, steps, effects, final,
                   pairs, left_out)


def _ranking(sc: _Scores, rf: _Refits, spec: FitSpec, opts, freqs) -> list:
    """The first step's ranking (every candidate by score when nothing was refitted); each
    step's list sorted: refitted first (by penalised held-out improvement), then by score."""
    if rf.steps:
        ranking = rf.steps[0]
    else:
        ranking = [
            _entry(sc.cands, _effects.by_name(sc.cands, col["effect"]), col, None, prev=None,
                   before=None, noise_rss=None, W_test=rf.W_test, freqs=freqs, spec=spec,
                   opts=opts)
            for col in sc.ranked
        ]
    for rk in rf.steps or [ranking]:
        rk.sort(
            key=lambda e: (
                (0 if e["valid"] else 1, -e["penalised_improvement"])
                if e["refitted"]
                else (2, -e["score"])
            )
        )
    return ranking


_EFFECT_KEYS = ("effect", "share_of_excess", "heldout_gap_after", "title", "step", "score",
                "explained_fraction", "penalised_improvement", "fitted", "aliases", "joint_with",
                "replaces")
_STEP_KEYS = ("effect", "score", "significant", "refitted", "valid", "share_of_excess",
              "explained_fraction", "heldout_gap_after", "penalised_improvement", "margin_ok",
              "invalid_because", "members", "replaces")


def diagnose(
    cfg, spec: FitSpec, ds, *, fitted=None, log=print, opts=None, only=None, refit=True
) -> dict:
    """Run the diagnosis; return the JSON document (docs/diagnose.md), with the arrays the
    report's figures need under the private key "_arrays".

    Arguments:
        cfg: the `Config`; spec: its `FitSpec`; ds: the `Dataset`.
        fitted: a `fitted.json` to read the baseline from instead of fitting it.
        log: progress sink (one line per call).
        opts: options (`parse_options`), default `DEFAULTS`.
        only: restrict the catalogue to these candidate names (tests, benchmarks).
        refit: False stops after the score test (no held-out comparison; a gap is then
            reported as "unexplained").
    """
    t_start = time.perf_counter()
    opts = DEFAULTS if opts is None else DiagnoseOptions.from_mapping(opts)
    b = _fitted_baseline(cfg, spec, ds, opts, fitted=fitted, log=log)
    for c, g in _doc.missed(b).items():  # a wrong name, sign, unit or zero, not physics
        log(missed_channel_warning(c, g))
    sc = _scores(b, spec, opts, only, log)
    scale = np.asarray(b.prep.scale)
    roles = {r: "fit" for r in b.prep.fit_ids} | {r: "heldout" for r in b.prep.heldout_ids}
    where_all = where_analysis(b.W_all, sc.W_score, sc.rt, model_ch=b.ev_all.model,
                               noise=b.noise, scale=scale, ds=b.ds, spec=spec, freqs=b.freqs,
                               opts=opts, rate=b.rate, roles=roles)
    noise_ok = all(not e["model_error"] for e in where_all)
    any_sig = any(c["significant"] for c in sc.ranked)
    rf = _refits(b, sc, spec, opts, run=refit and (not noise_ok or any_sig), log=log)
    before = rf.before
    excess_before = max(before.rss - rf.noise_rss_test, 0.0) if before is not None else None
    ranking = _ranking(sc, rf, spec, opts, b.freqs)
    gap_on_test = (
        before is not None and excess_before > opts.min_excess_fraction * before.rss
    )
    verdict, chosen = decide(
        noise_ok, any_sig, before is not None, gap_on_test, rf.effects,
        opts.explained_fraction
    )
    after = rf.final if rf.effects else None
    for e in b.artefacts:
        log(f"  artefact: {e['what']} in {e['channel']}"
            + (f" at {e['frequency_hz']:g} Hz" if e["frequency_hz"] else f" (run {e['run']})")
            + f", {artefact_size(e)}")
    doc = {
        "format": "pantojax-diagnose/1",
        "verdict": verdict,
        "where": _doc.where_doc(b.artefacts, where_all),
        "ranking": ranking,
        "chosen": chosen,
        "effects": [{k: e[k] for k in _EFFECT_KEYS} for e in rf.effects],
        "left_out": rf.left_out,
        "steps": [
            [{k: e.get(k) for k in _STEP_KEYS} for e in rk if e["significant"] or e["refitted"]]
            + [{k: e.get(k) for k in _STEP_KEYS} for e in pairs]
            for rk, pairs in zip(rf.steps, rf.pairs)
        ],
        "heldout_gap_before": before.gap if before is not None else None,
        "heldout_gap_after": (after or before).gap if before is not None else None,
        "heldout": _doc.heldout_doc(rf, after, excess_before, scale),
        "gap_map": where_all,
        "noise": {
            "consistent_with_noise": noise_ok,
            "run_channels_with_model_error": sum(e["model_error"] for e in where_all),
            "run_channels": len(where_all),
            "recorder_filter": b.recorder.summary() if b.recorder is not None else None,
            # drift (or a slow settling) seen in the records: the baseline was then fitted
            # up to the sensors' offsets; what it was is in `where` ("seen_in": "residual")
            "records_drift": _doc.slow_motion(b.record_drift),
            # a slow motion in one run of a sensor alone: taken for settling, not drift
            "records_settling": _doc.slow_motion(b.record_settling),
        },
        "scores": {
            "columns": sc.cols,
            "n_columns": len(sc.cols),
            "residual_variance_ratio": sc.sigma2,
            "dof": sc.dof,
            "mode_grid_hz": list(sc.grid),
        },
        "baseline": _doc.baseline_doc(b, spec),
        "thresholds": opts.to_json(),
        "dataset": {"path": str(spec.dataset), "name": b.ds.name, "synthetic": b.ds.synthetic},
        "config": cfg.path,
        "wall_time_s": time.perf_counter() - t_start,
    }
    doc["_arrays"] = {
        "W_all": b.W_all,
        "model_all": b.ev_all.model,
        "W_test": rf.W_test,
        "before": before,
        "after": after,
        "freqs": b.freqs,
    }
    return doc
