"""Pruning the sequential selection's effects: each chosen effect refitted out of the final
model and left out where it no longer earns its place beside the others, and the refits of
a later step that were invalid only beside it judged again (docs/diagnose.md, "Sequential
selection", item 6)."""

from __future__ import annotations

import math

from . import effects as _effects
from .entries import SWAP_REFITS, _entry_fitted, _evidence, _invalid, _penalised
from .refit import Part, part_from_outcome, refit_all


def rejudged(effects, parts, final, steps, step_outcomes, left_out, ctx, cands, before,
              noise_rss, log):
    """After effects were left out (`pruned`), the refits of a later step that were invalid
    only beside them are judged again: each such candidate (its refit's penalised improvement
    within `alias_evidence` of the chosen one's, or above it) is refitted in the chosen
    effect's place in the final model, and replaces it where the held-out runs prefer it by
    more than `alias_evidence` (a BIC difference, its parameters counted). A ram delay's
    refit at step 2 was invalid only because a head mode chosen at step 1 then fitted an
    initial deflection the excitation does not drive, and a lag on both sensors was chosen
    in its stead; once the head mode is left out, the choice between the two is made again
    without it. At most `SWAP_REFITS` such refits.
    Returns (effects, final outcome)."""
    opts, W_test, freqs, spec = ctx["opts"], ctx["W_test"], ctx["freqs"], ctx["spec"]
    first_gone = min(e["step"] for e in left_out)
    chosen = {p.cand.name for p in parts}
    jobs, meta = [], {}
    for e in effects:
        if e["step"] <= first_gone or e.get("joint_with") or e.get("replaces"):
            continue
        ranking, outcomes = steps[e["step"] - 1], step_outcomes[e["step"] - 1]
        own = next((r for r in ranking if r["effect"] == e["effect"]), None)
        if own is None or own.get("penalised_improvement") is None:
            continue
        for r in ranking:
            y = r["effect"]
            if (y in chosen or not r.get("refitted") or r.get("valid")
                    or y not in outcomes or r.get("penalised_improvement") is None
                    or r["penalised_improvement"] < own["penalised_improvement"]
                    - opts.alias_evidence or len(jobs) == SWAP_REFITS):
                continue
            c = _effects.by_name(cands, y)
            new = [part_from_outcome(q, final) for q in parts if q.cand.name != e["effect"]]
            new.append(part_from_outcome(Part(c, ()), outcomes[y]))
            name = f"{y} for {e['effect']}"
            jobs.append((name, new, {k: final.params[k] for k in spec.parameters}))
            meta[name] = (c, e, r)
    if not jobs:
        return effects, final
    log(f"  {len(jobs)} refit{'s' if len(jobs) > 1 else ''} of a later step, invalid beside"
        " the effects left out, judged again ...")
    out = refit_all(jobs, ctx, log)
    best = None
    for name, o in out.items():
        c, e, r = meta[name]
        if _invalid(cands, o, W_test, freqs):
            continue
        old = _effects.by_name(cands, e["effect"])
        dk = _penalised(c, W_test) - _penalised(old, W_test)
        pi = o.n * math.log(final.rss / max(o.rss, 1e-300)) - dk * math.log(o.n)
        if pi > opts.alias_evidence and (best is None or pi > best[0]):
            best = (pi, name, o)
    if best is None:
        return effects, final
    pi, name, o = best
    c, e, r = meta[name]
    log(f"  {c.name} in place of {e['effect']}: the held-out runs prefer it by {pi:.1f}"
        f" (held-out gap {final.gap:.4g} -> {o.gap:.4g})")
    fitted = {n: dict(_entry_fitted(lv, o)) for n, lv in o.keymap.items()}
    e_before = max(before.rss - noise_rss, 0.0)
    gain = ((max(final.rss - noise_rss, 0.0) - max(o.rss - noise_rss, 0.0)) / e_before
            if e_before > 0 else 0.0)
    swapped, run = [], 0.0
    for x in effects:
        if x is e:  # the new effect: the old one's share and what the swap gains
            x = dict(x, effect=c.name, title=r["title"], score=r["score"],
                     share_of_excess=x["share_of_excess"] + gain,
                     penalised_improvement=r["penalised_improvement"], aliases=[],
                     replaces=[*x.get("replaces", []), e["effect"]])
        run += x["share_of_excess"]
        swapped.append(dict(x, fitted=fitted, explained_fraction=run,
                            heldout_gap_after=(None if x["step"] >= e["step"]
                                               else x["heldout_gap_after"])))
    swapped[-1]["heldout_gap_after"] = o.gap
    return swapped, o


def pruned(effects, parts, final, ctx, cands, before, noise_rss, log):
    """The chosen effects, less any that those chosen after it made redundant: each is
    refitted out of the final model (every other effect and the baseline's parameters
    refitted, from where the final fit left them), and one that no longer earns its place
    beside the others by the test that admitted it (`_evidence`: a positive penalised
    held-out improvement clearing the noise and share margins, its parameters counted) is
    left out, the weakest first, and the rest tested again. A head mode chosen at step 1
    with a link mode, as a pair, stood in for the ram delay that step 2 then added beside a
    sensor lag (rigsim's link mode + ram delay). The remaining effects' shares are scaled to
    the final model's explained fraction (in proportion to their shares), and their
    `fitted` values are the final model's. Returns (effects, final outcome, left_out:
    {effect, step, evidence, heldout_gap_without, share_of_excess} per effect left out)."""
    opts, W_test, freqs = ctx["opts"], ctx["W_test"], ctx["freqs"]
    e_before = max(before.rss - noise_rss, 0.0)
    left_out = []
    while len(parts) >= 2:
        base_vals = {k: final.params[k] for k in ctx["spec"].parameters}
        jobs = [(f"without {p.cand.name}",
                 [part_from_outcome(q, final) for q in parts if q is not p], base_vals)
                for p in parts]
        log(f"  each of the {len(parts)} chosen effects refitted out of the model ...")
        out = refit_all(jobs, ctx, log)
        weakest = None
        for p, (name, _, _) in zip(parts, jobs):
            o = out.get(name)
            if o is None or _invalid(cands, o, W_test, freqs):
                continue  # no valid model without it: it stays
            pi, ok = _evidence(final, o, _penalised(p.cand, W_test), e_before, noise_rss, opts)
            if pi > 0 and ok:
                continue  # it still earns its place beside the others
            if weakest is None or pi < weakest[0]:
                weakest = (pi, p, o)
        if weakest is None:
            break
        pi, p, o = weakest
        name = p.cand.name
        log(f"  {name} left out: beside the others it no longer earns its place (penalised"
            f" held-out evidence {pi:.1f}); held-out gap {final.gap:.4g} -> {o.gap:.4g}"
            " without it")
        gone = next(e for e in effects if e["effect"] == name)
        left_out.append({"effect": name, "step": gone["step"], "evidence": float(pi),
                         "heldout_gap_without": o.gap,
                         "share_of_excess": gone["share_of_excess"]})
        parts = [part_from_outcome(q, o) for q in parts if q is not p]
        final = o
        effects = _rescaled([e for e in effects if e["effect"] != name], gone, o, before,
                            noise_rss)
    return effects, parts, final, left_out


def _rescaled(effects, gone, o, before, noise_rss):
    """The effects left after `gone` (its entry) was left out (`pruned`), their shares
    scaled in proportion to sum to what the final model `o` explains, the running explained
    fraction recomputed, the last one's gap the final one's and that of an entry of `gone`'s
    step or later (it was measured with `gone` in) None, and every `fitted` the final
    model's; a `joint_with` naming the effect left out is cleared."""
    e_before = max(before.rss - noise_rss, 0.0)
    total = (e_before - max(o.rss - noise_rss, 0.0)) / e_before if e_before > 0 else 0.0
    weights = [max(e["share_of_excess"], 0.0) for e in effects]
    w_sum = sum(weights)
    out, run = [], 0.0
    for e, w in zip(effects, weights):
        share = total * (w / w_sum if w_sum > 0 else 1.0 / len(effects))
        run += share
        out.append(dict(e, share_of_excess=share, explained_fraction=run,
                        heldout_gap_after=(None if e["step"] >= gone["step"]
                                           else e["heldout_gap_after"]),
                        joint_with=(None if e.get("joint_with") == gone["effect"]
                                    else e.get("joint_with")),
                        fitted={n: dict(_entry_fitted(lv, o)) for n, lv in o.keymap.items()}))
    if out:
        out[-1]["heldout_gap_after"] = o.gap
    return out
