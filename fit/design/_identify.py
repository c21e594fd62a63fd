"""What an information matrix says about the parameters, in numbers and in words.

In log-parameters (relative errors), the covariance the information predicts is its
inverse; its eigenvectors with the smallest eigenvalues are the parameter combinations the
data pin down worst (a combination v, |v| = 1, is known to 1 / sqrt(lambda) relative). A
combination is named by its large components: two of one sign "move together" (raising both
leaves the traces nearly unchanged), of opposite signs they trade off.
"""

import numpy as np

WEAK_RELATIVE = 0.05  # as the fit's own weakly_identified rule: relative stderr > 5 %
BIG_COMPONENT = 0.3  # an eigenvector component that counts in the words


def predicted(cov: np.ndarray, names, values) -> dict:
    """Standard errors and correlations from a covariance of log-parameters, at `values`
    (same order as `names`); `logdet` is -log det cov (the design criterion)."""
    rel = np.sqrt(np.maximum(np.diag(cov), 0.0))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = np.nan_to_num(cov / np.outer(rel, rel))
    return {
        "stderr": {n: float(r * v) for n, r, v in zip(names, rel, values)},
        "relative_stderr": {n: float(r) for n, r in zip(names, rel)},
        "correlation": {"names": list(names), "matrix": np.round(corr, 6).tolist()},
        "logdet": -float(np.linalg.slogdet(cov)[1]),
    }


def combination_words(v, names) -> str:
    """One eigenvector in words."""
    order = np.argsort(-np.abs(v))
    big = [i for i in order if abs(v[i]) >= BIG_COMPONENT]
    if len(big) <= 1:
        return f"{names[order[0]]} on its own"
    lead = big[0]
    same = [names[i] for i in big[1:] if np.sign(v[i]) == np.sign(v[lead])]
    opp = [names[i] for i in big[1:] if np.sign(v[i]) != np.sign(v[lead])]
    parts = []
    if same:
        parts.append(f"{' and '.join([names[lead], *same])} move together")
    if opp:
        who = names[lead] if not same else f"{names[lead]} (with {', '.join(same)})"
        parts.append(f"{who} trades off against {' and '.join(opp)}")
    return "; ".join(parts)


def identifiability(info: np.ndarray, names, *, fixers=None) -> dict:
    """Eigenvalues and eigenvectors of `info` (log-parameters), weakest first, each with
    its relative standard error, its words and, where `fixers` (v -> list of run labels)
    is given, the runs that carry most information about it."""
    lam, vecs = np.linalg.eigh(0.5 * (info + info.T))
    combos = []
    for k in range(len(lam)):
        v = vecs[:, k]
        v = v * np.sign(v[np.argmax(np.abs(v))])
        rel = float(1.0 / np.sqrt(lam[k])) if lam[k] > 0 else float("inf")
        c = {
            "eigenvalue": float(lam[k]),
            "relative_stderr": rel if np.isfinite(rel) else None,
            "vector": {n: round(float(x), 6) for n, x in zip(names, v)},
            "words": combination_words(v, names),
            "weak": bool(not np.isfinite(rel) or rel > WEAK_RELATIVE),
        }
        if fixers is not None:
            c["runs_that_fix_it"] = fixers(v)
        combos.append(c)
    worst = combos[0]
    summary = f"worst-determined combination: {worst['words']}" + (
        f" (relative stderr {worst['relative_stderr']:.3g})"
        if worst["relative_stderr"] is not None
        else " (not determined at all)"
    )
    if worst.get("runs_that_fix_it"):
        verb = "pin it down" if " on its own" in worst["words"] else "separate them"
        summary += f"; runs at {', '.join(worst['runs_that_fix_it'])} {verb}"
    return {
        "space": "log-parameters: a combination v moves log p by v (relative changes)",
        "eigenvalues": [float(x) for x in lam],
        "condition_number": float(lam[-1] / lam[0]) if lam[0] > 0 else None,
        "combinations": combos,
        "summary": summary,
    }


def fixers_from(info_per_run, cost, labels, top: int = 3):
    """v -> the `top` runs with the most information about v per second of test time."""

    def fix(v):
        per_s = np.einsum("p,ipq,q->i", v, info_per_run, v) / cost
        return [labels[i] for i in np.argsort(-per_s)[:top]]

    return fix


def fitted_identifiability(prob, u, cov_u, names) -> dict:
    """The identifiability report of a fit (for fitted.json): the information is the
    inverse of the fit's Gauss-Newton covariance, in log-parameters.

    A parameter pinned at a bound (its bounded-log map is flat there) or a covariance that
    is not finite carries no information to report: such parameters are left out and
    listed under `excluded`, so the fit still ends in a result."""
    from ._information import to_log_params

    cov_u = np.asarray(cov_u, dtype=float)
    d = np.asarray(prob.dparams_du(np.asarray(u)))
    keep = np.isfinite(d) & (np.abs(d) > 0) & np.all(np.isfinite(cov_u), axis=1)
    excluded = [n for n, k in zip(names, keep) if not k]
    if not keep.any():
        return {"excluded": excluded, "summary": "no parameter is determined by this fit"}
    idx = np.flatnonzero(keep)
    sub = cov_u[np.ix_(idx, idx)]
    info = to_log_params(_Sub(prob, idx), np.asarray(u), np.linalg.pinv(sub))
    rep = identifiability(info, [names[i] for i in idx])
    rep["excluded"] = excluded
    rep["note"] = (
        "from the fit's Gauss-Newton covariance; python -m fit design names the runs that"
        " would fix the weak combinations"
    )
    return rep


class _Sub:
    """The problem's parameter maps restricted to the kept parameters."""

    def __init__(self, prob, idx):
        self._prob, self._idx = prob, idx

    def dparams_du(self, u):
        return np.asarray(self._prob.dparams_du(u))[self._idx]

    def to_params(self, u):
        return np.asarray(self._prob.to_params(u))[self._idx]
