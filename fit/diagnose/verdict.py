"""Sequential selection of effects and the verdict (`decide`)."""

from __future__ import annotations

import math

import numpy as np

from .._run import (
    short_name,
)
from . import alias as _alias
from . import effects as _effects
from .entries import (
    SWAP_REFITS,
    _effect_doc,
    _entry_fitted,
    _evidence,
    _invalid,
    _move_entry,
    _pair_effects,
    _penalised,
    _swap_effects,
    judged,
    lead_pairs,
    pair_entry,
)
from .noise_model import whiten
from .pruning import pruned, rejudged
from .refit import (
    Part,
    _evaluate,
    _nuisance0,
    part_from_column,
    part_from_outcome,
    refit_all,
    refit_validity,
    switched_off,
)
from .score import column_stats, project, rank_families, refit_order, score_candidates
from .windows import _skip_start


def _entry(cands, cand, col, o, *, prev, before, noise_rss, W_test, freqs, spec, opts):
    """One ranking entry: the candidate's score and, when refitted (outcome `o`, with the
    effects chosen before it), how far it got against the model before it (`prev`) and
    against the baseline (`before`)."""
    entry = {
        "effect": cand.name,
        "title": cand.title,
        "score": col["score"],
        "p_value": col["p_value"],
        "significant": col["significant"],
        "critical_score": col["critical"],
        "admissible_sign": col["admissible"],
        "best_grid_hz": col["grid_value"],
        "one_step": {
            "name": cand.amplitude.name,
            "value": col["one_step_value"],
            "unit": cand.amplitude.unit,
        },
        "refitted": o is not None,
        "heldout_gap_before": prev.gap if prev is not None else None,
        "heldout_gap_after": o.gap if o is not None else None,
    }
    if o is None:
        return entry
    invalid = _invalid(cands, o, W_test, freqs)  # every effect of the refit must stay genuine
    k_pen = _penalised(cand, W_test)
    pi, margin_ok = _evidence(o, prev, k_pen, max(before.rss - noise_rss, 0.0), noise_rss,
                              opts)
    leaves, _ = o.keymap[cand.name]
    entry.update(
        judged(o, prev, before, noise_rss, pi, margin_ok, k_pen, invalid),
        added_parameters=1 + len(cand.extra),
        fitted={lf.name: {"value": lf.physical(o.params[k]), "unit": lf.unit}
                for lf, k in leaves},
        baseline_refitted={short_name(k): o.params[k] for k in spec.parameters},
        heldout_by_band_after=o.by_band,
    )
    return entry


def select_effect(ranking):
    """The effect to add at one step of the sequential selection, or None: among the valid
    refits whose held-out penalised improvement over the model before them is positive and
    whose drop in held-out residual power clears the noise margin (`margin_ok`), the one
    with the largest penalised improvement."""
    good = [
        e
        for e in ranking
        if e["refitted"] and e["valid"] and e["penalised_improvement"] > 0 and e["margin_ok"]
    ]
    return max(good, key=lambda e: e["penalised_improvement"]) if good else None


def decide(noise_ok, any_sig, judged, gap_on_test, effects, explained_fraction):
    """The verdict and the chosen effects.

    Arguments:
        noise_ok: every run-channel passed the noise tests.
        any_sig: some candidate's score is significant.
        judged: the held-out comparison ran; gap_on_test: it confirmed a gap.
        effects: the effects added one after another (`select_effect` at each step), each
            with `effect` and `explained_fraction`, the share of the baseline's excess
            held-out power that it and those before it remove together.
        explained_fraction: the share of the excess the combination must remove.
    """
    if (noise_ok and not any_sig) or (judged and not gap_on_test):
        # white residuals and no score significant; or whatever the noise tests or the scores
        # flagged, the held-out runs do not confirm it (their residual power is the noise
        # model's): the held-out comparison is the arbiter of both screens
        return "no_significant_gap", []
    if effects and gap_on_test and effects[-1]["explained_fraction"] >= explained_fraction:
        return "explained", [e["effect"] for e in effects]
    return "unexplained", []


def rescore(o, cands, W_all, noise, freqs, opts, log):
    """The score test re-run at an augmented model `o` (fitted on the training runs) over
    every window, for the candidates not yet in it; whitened by the baseline's noise model.
    Returns (ranked families, projected columns)."""
    ev = _evaluate(o.prob, o.u, W_all, _nuisance0(W_all, o.n_state), freqs)
    W_score = _skip_start(W_all, opts.score_skip_fraction)
    r, A, B, E, ok, col_meta = score_candidates(cands, o.prob, o.u, ev.V, W_score, log)
    bad = ~np.asarray(ok)
    if bad.any():  # windows the augmented model cannot simulate drop out of the test
        log(f"  {int(bad.sum())} windows could not be simulated; left out of the score test")
        for x in (r, A, B, E):
            x[bad] = 0.0
    rw, Aw, Bw, Ew = whiten(W_score, noise, r, A, B, E)
    n = int(W_score.mask[~bad].sum())
    rt, Et, dof = project(rw, Aw, Bw, Ew, n)
    cols, _ = column_stats(rt, Et, dof, col_meta, opts.alpha)
    return rank_families(cols, cands), Et


def sequential(ctx, ranked, Et, cands, before, noise_rss, log):
    """Add effects one after another while the held-out runs confirm each (docs/diagnose.md).

    `ctx` holds what every refit needs (model0, spec, prep, W_train, W_test, W_all, noise,
    ds, opts, options, freqs, base_values, free_offsets). Returns (steps: the ranking
    entries of every step, pairs: the entries of the pairs refitted at every step, effects:
    the chosen effects in order, final: the outcome with all of them, or `before`)."""
    opts = ctx["opts"]
    spec = ctx["spec"]
    steps, pair_steps, effects, parts, prev = [], [], [], [], before
    step_outcomes = []  # per step: name -> the singles' refit outcomes
    for step in range(opts.max_effects):
        if step > 0:
            e_prev = max(prev.rss - noise_rss, 0.0)
            if e_prev <= opts.min_excess_fraction * prev.rss:
                break  # what is left is noise
            if e_prev < opts.min_effect_share * max(before.rss - noise_rss, 0.0):
                # no further effect can remove min_effect_share of the baseline's excess
                # (it cannot remove more than is left): spare the score test and refits
                break
            left = [c for c in cands if c.name not in {p.cand.name for p in parts}]
            names = ", ".join(e["effect"] for e in effects)
            log(f"step {step + 1}: score test at the model with {names} ...")
            ranked, Et = rescore(prev, left, ctx["W_all"], ctx["noise"], ctx["freqs"], opts, log)
        base_vals = {k: prev.params[k] for k in spec.parameters} if step else ctx["base_values"]
        picked = refit_order(ranked, Et, opts.top_k,
                             nonlinear={c.name for c in cands if c.starts})
        todo = [(_effects.by_name(cands, col["effect"]), col)
                for col in picked + _alias.twins(ranked, Et, picked)]
        jobs = [(c.name, [*parts, part_from_column(c, col)], base_vals) for c, col in todo]
        outcomes = refit_all(jobs, ctx, log)
        step_outcomes.append(outcomes)
        ranking = [
            _entry(cands, _effects.by_name(cands, col["effect"]), col, outcomes.get(col["effect"]),
                   prev=prev, before=before, noise_rss=noise_rss, W_test=ctx["W_test"],
                   freqs=ctx["freqs"], spec=spec, opts=opts)
            for col in ranked
        ]
        steps.append(ranking)
        best = select_effect(ranking)
        pairs, pair_out = _pairs(best, picked, todo, ranking, parts, base_vals, outcomes, ctx,
                                 cands, prev, before, noise_rss, log)
        swaps, swap_out = _swaps(best, ranking, outcomes, parts, ctx, cands, prev, before,
                                 noise_rss, log)
        pair_steps.append(pairs + swaps)
        best_pair = select_effect(pairs)
        best_swap = select_effect(swaps)
        lead = max((x for x in (best, best_pair, best_swap) if x is not None),
                   key=lambda x: x["penalised_improvement"], default=None)
        if lead is not None and lead is best_swap:
            o = swap_out[best_swap["effect"]]
            effects = _swap_effects(best_swap, ranking, effects, o, step)
            gone = set(best_swap["replaces"])
            parts = [part_from_outcome(p, o) for p in parts if p.cand.name not in gone] + [
                part_from_outcome(Part(_effects.by_name(cands, best_swap["members"][0]), ()), o)
            ]
            prev, parts = _converged(o, parts, effects, ctx, cands, before, noise_rss, log)
            continue
        if best_pair is not None and lead is best_pair:
            o = pair_out[best_pair["effect"]]
            effects += _pair_effects(best_pair, ranking, outcomes, o, step)
            parts = [part_from_outcome(p, o) for p in parts] + [
                part_from_outcome(Part(_effects.by_name(cands, n), ()), o)
                for n in best_pair["members"]
            ]
            prev, parts = _converged(o, parts, effects, ctx, cands, before, noise_rss, log)
            continue
        if best is None:
            break
        o = outcomes[best["effect"]]
        al = _alias.aliases(best, ranking, outcomes, prev, ctx["W_test"], ctx["prep"].scale, opts)
        parts = [part_from_outcome(p, o) for p in parts]
        parts.append(part_from_outcome(Part(_effects.by_name(cands, best["effect"]), ()), o))
        effects.append(_effect_doc(best, o, step, al))
        prev, parts = _converged(o, parts, effects, ctx, cands, before, noise_rss, log)
    effects, parts, prev, left_out = pruned(effects, parts, prev, ctx, cands, before,
                                            noise_rss, log)
    if left_out:
        effects, prev = rejudged(effects, parts, prev, steps, step_outcomes, left_out, ctx,
                                 cands, before, noise_rss, log)
    return steps, pair_steps, effects, prev, left_out


def _converged(o, parts, effects, ctx, cands, before, noise_rss, log):
    """The model chosen at a step, its refit continued once where the iteration cap
    (`refit_iterations`) stopped it: a later step's refit starts where this one stopped and
    runs as many iterations again, so an unfinished fit would credit the next effect with
    what mere convergence gives.
    The continued fit is the least-squares estimate and is kept if it stays valid, whichever
    way the held-out gap moves; the change goes to the step's effects (`effects` entries of
    the last step, in proportion to their shares). Returns (outcome, parts)."""
    opts = ctx["opts"]
    if o.iterations < opts.refit_iterations:
        return o, parts
    name = " + ".join(p.cand.name for p in parts)
    log(f"  {name}: stopped at {o.iterations} iterations; continued ...")
    base_vals = {k: o.params[k] for k in ctx["spec"].parameters}
    c = refit_all([(name, parts, base_vals)], ctx, log).get(name)
    if c is None or _invalid(cands, c, ctx["W_test"], ctx["freqs"]):
        return o, parts
    e_before = max(before.rss - noise_rss, 0.0)
    gain = ((max(o.rss - noise_rss, 0.0) - max(c.rss - noise_rss, 0.0)) / e_before
            if e_before > 0 else 0.0)
    mine = [e for e in effects if e["step"] == effects[-1]["step"]]
    weights = [max(e["share_of_excess"], 0.0) for e in mine]
    total = sum(weights) or float(len(mine))
    added = 0.0
    for e, w in zip(mine, weights):
        share = gain * (w if sum(weights) else 1.0) / total
        added += share
        e["share_of_excess"] += share
        e["explained_fraction"] += added
        e["fitted"] = {n: dict(_entry_fitted(lv, c)) for n, lv in c.keymap.items()}
    mine[-1]["heldout_gap_after"] = c.gap
    mine[-1]["continued_iterations"] = c.iterations
    return c, [part_from_outcome(p, c) for p in parts]


def _pairs(best, picked, todo, ranking, parts, base_vals, outcomes, ctx, cands, prev, before,
           noise_rss, log):
    """Where neither the effects chosen so far nor any single refit of a step reaches
    `explained_fraction` and the held-out gap left is confirmed (as for the baseline,
    `min_excess_fraction`), the pairs of its
    `pair_refits` leading candidates refitted together (two effects can each make the
    held-out fit worse alone and explain it together: each alone drags the baseline's
    parameters to stand in for the other), less two laws of one effect.
    A candidate refitted beyond the lead whose own refit did not earn its place (penalised
    improvement <= 0: the pattern of a member that needs its partner) is paired with each
    leading candidate too, at most `pair_refits` such pairs. Returns (entries,
    name -> Outcome)."""
    opts = ctx["opts"]
    if best is not None and best["explained_fraction"] >= opts.explained_fraction:
        return [], {}
    e_before, e_prev = max(before.rss - noise_rss, 0.0), max(prev.rss - noise_rss, 0.0)
    if e_prev <= opts.min_excess_fraction * prev.rss:
        return [], {}  # no confirmed gap left (the verdict does not look at the refits)
    if e_before > 0 and (e_before - e_prev) / e_before >= opts.explained_fraction:
        return [], {}  # the effects chosen so far already explain enough
    n_lead = min(len(picked), opts.pair_refits)
    lead = todo[:n_lead]
    by = {e["effect"]: e for e in ranking}
    partners = [
        (c, col) for c, col in todo[n_lead:]
        if by.get(c.name, {}).get("refitted")
        and (by[c.name].get("penalised_improvement") or 0.0) <= 0.0
    ] if n_lead > 1 else []
    jobs = [
        (f"{a.name}+{b.name}",
         [*parts, part_from_column(a, ca), part_from_column(b, cb)], base_vals)
        for (a, ca), (b, cb) in lead_pairs(lead, partners, limit=opts.pair_refits)
    ]
    if not jobs:
        return [], {}
    log(f"  no single effect explains {opts.explained_fraction:g} of the excess: "
        f"{len(jobs)} pairs refitted together ...")
    out = refit_all(jobs, ctx, log)
    entries = [
        pair_entry(name.split("+"), cands, o, outcomes, prev=prev, before=before,
                   noise_rss=noise_rss, W_test=ctx["W_test"], freqs=ctx["freqs"], opts=opts)
        for name, o in out.items()
    ]
    return entries, out


def _swaps(best, ranking, outcomes, parts, ctx, cands, prev, before, noise_rss, log):
    """Where a step's refit of a candidate (itself genuine) switches effects chosen before it
    off (their amplitudes end at their lower bounds: it does their work, as a ram delay does
    two sensor lags'), the candidate refitted in their place, from where that refit left
    every effect: the refit itself is not credited (`refit_validity`), and without the swap
    the selection would keep the stand-ins. Only swaps that could beat the step's best
    addition are refitted (the switched-off effects' penalty is all they can gain over the
    refit that switched them off), `SWAP_REFITS` at most. A swap's evidence is that of a
    step against the model before it, counting the parameters it adds less those it
    removes. Returns (entries, name -> Outcome)."""
    if not parts:
        return [], {}
    opts, W_test, freqs, spec = ctx["opts"], ctx["W_test"], ctx["freqs"], ctx["spec"]
    floor = max(best["penalised_improvement"], 0.0) if best is not None else 0.0
    found = []
    for e in ranking:
        o = outcomes.get(e["effect"])
        if o is None or e["valid"]:
            continue
        c = _effects.by_name(cands, e["effect"])
        off = [p for p in parts if switched_off(p.cand, o)]
        kept = [p for p in parts if p not in off]
        if not off or any(refit_validity(q.cand, o, W_test, freqs) for q in [*kept, Part(c, ())]):
            continue  # only the effects switched off made the refit invalid
        gain = sum(_penalised(p.cand, W_test) for p in off) * math.log(o.n)
        if e["penalised_improvement"] + gain > floor:
            found.append((e["penalised_improvement"] + gain, c, off, kept, o))
    found.sort(key=lambda x: -x[0])
    jobs, meta = [], {}
    for _, c, off, kept, o in found[:SWAP_REFITS]:
        name = f"{c.name} for {' + '.join(p.cand.name for p in off)}"
        new = [part_from_outcome(p, o) for p in kept] + [part_from_outcome(Part(c, ()), o)]
        jobs.append((name, new, {k: o.params[k] for k in spec.parameters}))
        meta[name] = (c, off)
    if not jobs:
        return [], {}
    log(f"  {len(jobs)} candidate{'s' if len(jobs) > 1 else ''} refitted in place of the"
        " effects their refits switched off ...")
    out = refit_all(jobs, ctx, log)
    e_before = max(before.rss - noise_rss, 0.0)
    entries = []
    for name, o in out.items():
        c, off = meta[name]
        k_pen = _penalised(c, W_test) - sum(_penalised(p.cand, W_test) for p in off)
        pi, ok = _evidence(o, prev, k_pen, e_before, noise_rss, opts)
        entry = _move_entry(name, [c.name], o, prev, before, noise_rss, pi, ok, k_pen,
                            _invalid(cands, o, W_test, freqs))
        entries.append({**entry, "replaces": [p.cand.name for p in off]})
    return entries, out


