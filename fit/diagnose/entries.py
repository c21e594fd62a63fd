"""The entries of the sequential selection's steps and their evidence: the parameters a
candidate adds to the penalty, the held-out evidence of a refit against the model before it,
a pair's and a swap's entries, and the `effects` documents they become."""

from __future__ import annotations

import math

from . import effects as _effects
from .refit import refit_validity

# At most this many swaps (a candidate refitted in place of the effects chosen before it
# that its own refit switched off) per step of the sequential selection, and as many
# refits judged again after pruning (`pruning.rejudged`).
SWAP_REFITS = 2


def _penalised(c, W_test) -> int:
    """Parameters candidate `c` adds to the penalty: its leaves, and the per-window initial
    effect states fitted on the held-out windows."""
    return 1 + len(c.extra) + c.state_nuisance * W_test.n_windows


def _invalid(cands, o, W_test, freqs):
    """Why some effect of the refit `o` is not genuine (`refit_validity`), or None."""
    invalid = None
    for name in o.keymap:
        invalid = invalid or refit_validity(_effects.by_name(cands, name), o, W_test, freqs)
    return invalid


def _evidence(o, ref, k_pen, e_before, noise_rss, opts):
    """(penalised held-out improvement of the refit `o` over the model `ref`, with `k_pen`
    parameters more; whether its drop clears the margins): a drop the noise floor's error
    could make, or a sliver of the baseline's excess `e_before`, is no evidence for naming
    one more effect."""
    pi = o.n * math.log(ref.rss / max(o.rss, 1e-300)) - k_pen * math.log(o.n)
    e_ref, e_after = max(ref.rss - noise_rss, 0.0), max(o.rss - noise_rss, 0.0)
    ok = bool(ref.rss - o.rss >= opts.step_margin * noise_rss) and (
        e_before <= 0 or (e_ref - e_after) / e_before >= opts.min_effect_share)
    return pi, ok


def pair_entry(names, cands, o, singles, *, prev, before, noise_rss, W_test, freqs, opts):
    """The entry of two candidates refitted together (outcome `o`) with the effects chosen
    before them. Its evidence is that of the sequential selection's next step, taken both
    ways: the pair must improve on the model before it (`prev`) and on each member's own
    refit (`singles`, name -> Outcome; `prev` where a member's refit failed) by the noise
    margin and a positive penalised improvement, each time counting the other member's
    parameters (per-window initial states included)."""
    k = {n: _penalised(_effects.by_name(cands, n), W_test) for n in names}
    invalid = _invalid(cands, o, W_test, freqs)
    e_before = max(before.rss - noise_rss, 0.0)
    pi, ok = _evidence(o, prev, sum(k.values()), e_before, noise_rss, opts)
    for a, b in (names, names[::-1]):  # b added to a's own refit
        pi_b, ok_b = _evidence(o, singles.get(a, prev), k[b], e_before, noise_rss, opts)
        ok = ok and ok_b and pi_b > 0
    return _move_entry("+".join(names), list(names), o, prev, before, noise_rss, pi, ok,
                       sum(k.values()), invalid)


def judged(o, prev, before, noise_rss, pi, ok, k_pen, invalid) -> dict:
    """The fields every refitted step entry carries: how much of the baseline's excess the
    refit `o` removes in all and over the model before it (`prev`), and its evidence."""
    e_before = max(before.rss - noise_rss, 0.0)
    e_prev, e_after = max(prev.rss - noise_rss, 0.0), max(o.rss - noise_rss, 0.0)
    return {
        "explained_fraction": (e_before - e_after) / e_before if e_before > 0 else 0.0,
        "share_of_excess": (e_prev - e_after) / e_before if e_before > 0 else 0.0,
        "heldout_rss_ratio": o.rss / prev.rss,
        "penalised_improvement": pi,
        "margin_ok": ok,
        "penalised_parameters": k_pen,
        "valid": invalid is None,
        "invalid_because": invalid,
    }


def _move_entry(name, members, o, prev, before, noise_rss, pi, ok, k_pen, invalid) -> dict:
    """The entry of a refit that changes more than one effect at a step (a pair, a swap)."""
    return {
        "effect": name,
        "members": members,
        "refitted": True,
        "significant": True,
        "heldout_gap_before": prev.gap,
        "heldout_gap_after": o.gap,
        **judged(o, prev, before, noise_rss, pi, ok, k_pen, invalid),
    }


def _effect_doc(e, o, step, aliases, joint_with=None):
    return {
        "effect": e["effect"],
        "title": e["title"],
        "step": step + 1,
        "score": e["score"],
        "share_of_excess": e["share_of_excess"],
        "explained_fraction": e["explained_fraction"],
        "heldout_gap_after": o.gap,
        "penalised_improvement": e["penalised_improvement"],
        "fitted": {name: dict(_entry_fitted(lv, o)) for name, lv in o.keymap.items()},
        "aliases": aliases,
        "joint_with": joint_with,
        "replaces": [],
    }


def lead_pairs(lead, partners=(), limit=None):
    """The pairs of the leading (candidate, column) entries, in order, then each of
    `partners` (entries refitted beyond the lead) with each leading entry, at most `limit`
    of the partners' pairs; always less two laws of one effect (`effects.same_effect`: the
    smoothed and the sticking friction at one place)."""
    pairs = [
        (x, y)
        for i, x in enumerate(lead)
        for y in lead[i + 1:]
        if not _effects.same_effect(x[0].name, y[0].name)
    ]
    more = [(x, y) for y in partners for x in lead
            if not _effects.same_effect(x[0].name, y[0].name)]
    return pairs + more[:limit]


def _swap_effects(swap, ranking, effects, o, step):
    """The chosen effects after a swap: those it replaces taken out, the candidate added with
    their shares and the swap's own (the shares still sum to the explained fraction); an
    effect chosen together with a replaced one loses its `joint_with`."""
    gone = set(swap["replaces"])
    by = {e["effect"]: e for e in ranking}
    name = swap["members"][0]
    share = swap["share_of_excess"] + sum(e["share_of_excess"] for e in effects
                                          if e["effect"] in gone)
    kept = [dict(e, joint_with=None) if e.get("joint_with") in gone else e
            for e in effects if e["effect"] not in gone]
    doc = _effect_doc(dict(by[name], share_of_excess=share,
                           explained_fraction=swap["explained_fraction"],
                           penalised_improvement=swap["penalised_improvement"]), o, step, [])
    doc["replaces"] = list(swap["replaces"])
    return [*kept, doc]


def _pair_effects(pair, ranking, outcomes, o, step):
    """The two effects of a pair chosen together, in the order of their own refits'
    penalised improvement: the first with its own refit's share and gap (it may be
    negative: alone it made the held-out fit worse), the second with the rest of the pair's."""
    by = {e["effect"]: e for e in ranking}
    first, second = sorted(
        pair["members"],
        key=lambda n: -by[n]["penalised_improvement"] if by[n]["refitted"] else math.inf,
    )
    e1 = by[first]
    o1 = outcomes.get(first)
    if o1 is not None:
        d1 = _effect_doc(e1, o1, step, [], joint_with=second)
    else:  # its own refit failed: the pair's whole share goes to the second
        d1 = _effect_doc(dict(e1, share_of_excess=0.0,
                              explained_fraction=pair["explained_fraction"]
                              - pair["share_of_excess"],
                              penalised_improvement=None), o, step, [], joint_with=second)
        d1["heldout_gap_after"] = pair["heldout_gap_before"]
    e2 = dict(by[second], explained_fraction=pair["explained_fraction"],
              share_of_excess=pair["explained_fraction"] - d1["explained_fraction"],
              penalised_improvement=pair["penalised_improvement"])
    return [d1, _effect_doc(e2, o, step, [], joint_with=first)]


def _entry_fitted(keymap_value, o):
    leaves, _ = keymap_value
    for lf, k in leaves:
        yield lf.name, {"value": lf.physical(o.params[k]), "unit": lf.unit}
