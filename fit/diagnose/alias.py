"""Effects the held-out data cannot tell apart, and the refits that let them be told apart.

A first-order score test cannot separate two candidates whose projected score columns are
(nearly) parallel: for a time-invariant rig a delay of the drive and a common delay of all
responses are the same first-order column, and a first-order lag of both response sensors
is that column too (it differs from a delay only at second order, in gain,
1 / sqrt(1 + (w tau)^2)). `refit_order` skips such a twin of a better candidate, so the
held-out comparison never saw it. Here:

- `twins`: the significant candidates whose column is that near a refitted one's (skipped
  by `refit_order`, or ranked below its `top_k`), refitted as alternatives to the one they
  shadow (the refit, not the first-order column, decides between them);
- `aliases`: after a step's effect is chosen, the other valid refits of that step that the
  held-out runs cannot tell from it: their penalised held-out improvement is within
  `alias_evidence` of the chosen one's (N ln of the residual-power ratio less k ln N, a
  BIC difference; 10 is "very strong" evidence on the scale of Kass and Raftery 1995) and
  their fitted prediction changes on the held-out windows point the same way (cosine at
  least `alias_cosine`). Each is reported with the measured evidence, so a reader can see
  that the data name a class of effects rather than one.
"""

from __future__ import annotations

import math

import numpy as np

from .options import DEFAULTS

# the defaults of the options (a BIC-scale difference below which two refits are not told
# apart; how parallel their held-out prediction changes must be), for documents without them
ALIAS_EVIDENCE = DEFAULTS.alias_evidence
ALIAS_COSINE = DEFAULTS.alias_cosine


def collinear(X, norm, j, k, cos_max) -> bool:
    """Whether columns j and k of X are within `cos_max` (|cosine|) of each other."""
    return abs(float(X[:, j] @ X[:, k])) >= cos_max * norm[j] * norm[k]


def twins(ranked, Et, picked, *, cos_max=0.95, limit=2) -> list:
    """The significant candidates not among `picked` whose projected score column is within
    `cos_max` of a picked one's (best score first, at most `limit`): alternatives the score
    test cannot rank, to be refitted beside the candidate they shadow."""
    X = Et.reshape(-1, Et.shape[-1])
    norm = np.sqrt(np.einsum("ij,ij->j", X, X)) + 1e-300
    taken = {p["effect"] for p in picked}
    out = []
    for col in ranked:
        if len(out) == limit:
            break
        if not col["significant"] or col["effect"] in taken:
            continue
        if any(collinear(X, norm, col["column"], p["column"], cos_max) for p in picked):
            out.append(col)
            taken.add(col["effect"])
    return out


def prediction_change(o, prev, W, scale) -> np.ndarray:
    """The change a refit `o` makes to the model's prediction of the windows `W` against the
    model before it (`prev`), every channel in the fit's scaled units, flattened."""
    parts = []
    for ci, c in enumerate(W.channels):
        d = (np.asarray(o.model_ch[c]) - np.asarray(prev.model_ch[c])) * W.mask[:, ci]
        parts.append(np.ravel(d) * float(scale[ci]))
    return np.concatenate(parts)


def cosine(a, b) -> float:
    na, nb = float(np.linalg.norm(a)), float(np.linalg.norm(b))
    if na <= 0 or nb <= 0 or not (math.isfinite(na) and math.isfinite(nb)):
        return 0.0
    return float(a @ b) / (na * nb)


def aliases(best, ranking, outcomes, prev, W_test, scale, opts) -> list[dict]:
    """The refits of one step that the held-out runs cannot tell from the chosen `best`
    (module docstring): each as {effect, evidence, cosine, share_of_excess, fitted}, where
    `evidence` is best's penalised improvement less the alternative's (>= 0)."""
    ev_max = opts.alias_evidence
    cos_min = opts.alias_cosine
    d_best = None
    out = []
    for e in ranking:
        if e["effect"] == best["effect"] or not e["refitted"] or e["effect"] not in outcomes:
            continue
        if not (e["valid"] and e["margin_ok"] and e["penalised_improvement"] > 0):
            continue
        gap = best["penalised_improvement"] - e["penalised_improvement"]
        if gap >= ev_max:
            continue
        if d_best is None:
            d_best = prediction_change(outcomes[best["effect"]], prev, W_test, scale)
        cos = cosine(d_best, prediction_change(outcomes[e["effect"]], prev, W_test, scale))
        if cos < cos_min:
            continue
        out.append(
            {
                "effect": e["effect"],
                "evidence": float(gap),
                "cosine": cos,
                "share_of_excess": e["share_of_excess"],
                "fitted": e["fitted"],
            }
        )
    return out


def alias_sentence(effect: dict, evidence_max: float = ALIAS_EVIDENCE) -> str:
    """The verdict's words for a chosen effect with aliases ('' without)."""
    al = effect.get("aliases") or []
    if not al:
        return ""
    names = ", ".join(
        f"{a['effect']} (held-out evidence {a['evidence']:.1f} < {evidence_max:g},"
        f" prediction cosine {a['cosine']:.3f})"
        for a in al
    )
    return f"; the held-out data cannot tell {effect['effect']} from {names}"
