"""Choosing runs: maximise log det of the parameters' information within a time budget.

Two methods, both measured on every call (design.json reports both; the better one is the
plan):

- exchange: a greedy start (add the run with the largest gain in log det per second that
  still fits the budget) followed by Fedorov exchanges (swap a planned run for a candidate
  while log det rises and the budget holds), then a final fill of any time left;
- relaxation: the continuous D-optimal design over time shares of the candidates
  (information per second; log det is concave in the shares), solved by the multiplicative
  algorithm, then rounded down to whole runs and the leftover time filled greedily.

Runs may repeat (a run made twice carries twice the information; its noise is independent).
`base` is information already in hand that the plan adds to (zero for a fresh campaign); a
tiny ridge keeps log det finite while a plan is still too small to determine everything.
"""

import dataclasses

import numpy as np


@dataclasses.dataclass(frozen=True)
class Plan:
    """counts[i] runs of candidate i; logdet of base + sum counts[i] info[i]."""

    method: str
    counts: np.ndarray
    logdet: float
    seconds: float


def logdet(M: np.ndarray) -> float:
    sign, v = np.linalg.slogdet(M)
    return float(v) if sign > 0 else -np.inf


def _ridge(info, base):
    P = info.shape[1]
    scale = float(np.mean(np.trace(info, axis1=1, axis2=2))) / P
    return base + 1e-9 * max(scale, 1e-300) * np.eye(P)


def _gain(Minv, info):
    """log det(M + info_i) - log det(M) for every i, by the matrix determinant lemma form
    log det(I + M^-1 info_i)."""
    P = Minv.shape[0]
    X = np.einsum("pq,iqr->ipr", Minv, info) + np.eye(P)
    s, v = np.linalg.slogdet(X)
    return np.where(s > 0, v, -np.inf)


def _fill(M, counts, info, cost, left):
    """Add runs greedily (largest log det gain per second) while any fits in `left`."""
    while True:
        fits = cost <= left + 1e-9
        if not fits.any():
            return M, counts, left
        g = _gain(np.linalg.inv(M), info) / cost
        g[~fits] = -np.inf
        i = int(np.argmax(g))
        if not np.isfinite(g[i]) or g[i] <= 0:
            return M, counts, left
        M, counts[i], left = M + info[i], counts[i] + 1, left - cost[i]


def exchange(info, cost, budget, *, base=None, start=None, max_passes=200) -> Plan:
    """Greedy start (or `start` counts), Fedorov exchanges, final fill."""
    P = info.shape[1]
    base = np.zeros((P, P)) if base is None else base
    R = _ridge(info, base)
    counts = np.zeros(len(info), int) if start is None else np.asarray(start, int).copy()
    M = R + np.einsum("i,ipq->pq", counts, info)
    left = budget - float(counts @ cost)
    M, counts, left = _fill(M, counts, info, cost, left)
    for _ in range(max_passes):
        best, move = logdet(M) + 1e-10, None
        for j in np.flatnonzero(counts):
            Mj = M - info[j]
            ok = cost <= left + cost[j] + 1e-9
            vals = np.full(len(info), -np.inf)
            vals[ok] = [logdet(Mj + info[i]) for i in np.flatnonzero(ok)]
            i = int(np.argmax(vals))
            if vals[i] > best:
                best, move = vals[i], (j, i)
        if move is None:
            break
        j, i = move
        M = M - info[j] + info[i]
        counts[j] -= 1
        counts[i] += 1
        left += cost[j] - cost[i]
        M, counts, left = _fill(M, counts, info, cost, left)
    return Plan(
        "exchange",
        counts,
        logdet(base + np.einsum("i,ipq->pq", counts, info)),
        float(counts @ cost),
    )


def relaxation(info, cost, budget, *, base=None, iterations=3000) -> tuple[Plan, float]:
    """Continuous D-optimal time shares (multiplicative algorithm), rounded to runs.

    Returns:
        The rounded plan and the continuous optimum's log det (an upper bound for any plan
        when `base` is zero).
    """
    P = info.shape[1]
    base = np.zeros((P, P)) if base is None else base
    rate = info / cost[:, None, None]  # information per second
    w = np.full(len(info), 1.0 / len(info))
    for _ in range(iterations):
        M = base + budget * np.einsum("i,ipq->pq", w, rate)
        d = budget * np.einsum("pq,iqp->i", np.linalg.inv(M), rate)
        w = w * d / max(float(w @ d), 1e-300)
    bound = logdet(base + budget * np.einsum("i,ipq->pq", w, rate))
    counts = np.floor(w * budget / cost + 1e-9).astype(int)
    while counts @ cost > budget + 1e-9:  # rounding can overshoot only by float error
        counts[np.argmax(counts * cost)] -= 1
    R = _ridge(info, base)
    M = R + np.einsum("i,ipq->pq", counts, info)
    _, counts, _ = _fill(M, counts, info, cost, budget - float(counts @ cost))
    plan = Plan(
        "relaxation",
        counts,
        logdet(base + np.einsum("i,ipq->pq", counts, info)),
        float(counts @ cost),
    )
    return plan, bound


def best_plan(info, cost, budget, *, base=None) -> tuple[Plan, dict]:
    """Both methods, and the exchange started from the rounded relaxation; the best one and
    a comparison of all three (log det, seconds used)."""
    ex = exchange(info, cost, budget, base=base)
    rel, bound = relaxation(info, cost, budget, base=base)
    both = exchange(info, cost, budget, base=base, start=rel.counts)
    both = dataclasses.replace(both, method="relaxation+exchange")
    plans = [ex, rel, both]
    best = max(plans, key=lambda p: p.logdet)
    table = {
        p.method: {"logdet": p.logdet, "seconds": p.seconds, "runs": int(p.counts.sum())}
        for p in plans
    }
    table["continuous_bound_logdet"] = bound
    table["chosen"] = best.method
    return best, table
