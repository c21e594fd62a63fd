"""Choosing runs: maximise log det of the parameters' information within a time budget.

The criterion is -log det of the covariance the fit's estimate will have, S^-1 (S + Q) S^-1
(see `_information`): 2 log det S - log det (S + Q), which is log det S when the start
positions are noise-free (Q = 0). Two methods, both run on every call (design.json reports
both; the better one is the plan):

- exchange: a greedy start (add the run with the largest gain per second that still fits
  the budget) followed by Fedorov exchanges (swap a planned run for a candidate while the
  criterion rises and the budget holds), then a final fill of any time left;
- relaxation: the continuous D-optimal design of S over time shares of the candidates
  (information per second; log det is concave in the shares), by the multiplicative
  algorithm, rounded down to whole runs, the leftover time filled greedily on the full
  criterion (the relaxation itself ignores Q, which is not concave in the shares).

Runs may repeat (a run made twice carries twice the information; its noise is independent).
`base` is information already in hand that the plan adds to (none for a fresh campaign); a
tiny ridge keeps log det finite while a plan is still too small to determine everything.
"""

import dataclasses

import numpy as np


@dataclasses.dataclass(frozen=True)
class Plan:
    """counts[i] runs of candidate i; `logdet` the criterion of base + the runs."""

    method: str
    counts: np.ndarray
    logdet: float
    seconds: float


def logdet(M: np.ndarray) -> float:
    sign, v = np.linalg.slogdet(M)
    return float(v) if sign > 0 else -np.inf


def criterion(S, Q) -> np.ndarray:
    """2 log det S - log det (S + Q) (batched over leading axes); -inf where S is singular."""
    s1, v1 = np.linalg.slogdet(S)
    s2, v2 = np.linalg.slogdet(S + Q)
    return np.where((s1 > 0) & (s2 > 0), 2 * v1 - v2, -np.inf)


@dataclasses.dataclass(frozen=True)
class _Problem:
    S: np.ndarray  # (n, P, P)
    Q: np.ndarray
    cost: np.ndarray
    S0: np.ndarray  # base (+ ridge while searching)
    Q0: np.ndarray

    def totals(self, counts):
        return (
            self.S0 + np.einsum("i,ipq->pq", counts, self.S),
            self.Q0 + np.einsum("i,ipq->pq", counts, self.Q),
        )


def _problem(info, cost, base, q, base_q, ridge=True) -> _Problem:
    P = info.shape[1]
    q = np.zeros_like(info) if q is None else q
    S0 = np.zeros((P, P)) if base is None else base
    Q0 = np.zeros((P, P)) if base_q is None else base_q
    if ridge:
        scale = float(np.mean(np.trace(info, axis1=1, axis2=2))) / P
        S0 = S0 + 1e-9 * max(scale, 1e-300) * np.eye(P)
    return _Problem(info, q, np.asarray(cost, float), S0, Q0)


def _fill(pb: _Problem, counts, left):
    """Add runs greedily (largest criterion gain per second) while any fits in `left`."""
    while True:
        fits = pb.cost <= left + 1e-9
        if not fits.any():
            return counts, left
        S, Q = pb.totals(counts)
        g = (criterion(S + pb.S, Q + pb.Q) - criterion(S, Q)) / pb.cost
        g[~fits] = -np.inf
        i = int(np.argmax(g))
        if not np.isfinite(g[i]) or g[i] <= 0:
            return counts, left
        counts[i] += 1
        left -= pb.cost[i]


def _final(method, pb_exact: _Problem, counts) -> Plan:
    S, Q = pb_exact.totals(counts)
    return Plan(method, counts, float(criterion(S, Q)), float(counts @ pb_exact.cost))


def exchange(
    info, cost, budget, *, q=None, base=None, base_q=None, start=None, max_passes=200
) -> Plan:
    """Greedy start (or `start` counts), Fedorov exchanges, final fill."""
    pb = _problem(info, cost, base, q, base_q)
    counts = np.zeros(len(info), int) if start is None else np.asarray(start, int).copy()
    counts, left = _fill(pb, counts, budget - float(counts @ pb.cost))
    for _ in range(max_passes):
        S, Q = pb.totals(counts)
        best, move = float(criterion(S, Q)) + 1e-10, None
        for j in np.flatnonzero(counts):
            ok = pb.cost <= left + pb.cost[j] + 1e-9
            vals = criterion(S - pb.S[j] + pb.S, Q - pb.Q[j] + pb.Q)
            vals[~ok] = -np.inf
            i = int(np.argmax(vals))
            if vals[i] > best:
                best, move = vals[i], (j, i)
        if move is None:
            break
        j, i = move
        counts[j] -= 1
        counts[i] += 1
        left += pb.cost[j] - pb.cost[i]
        counts, left = _fill(pb, counts, left)
    return _final("exchange", _problem(info, cost, base, q, base_q, ridge=False), counts)


def relaxation(
    info, cost, budget, *, q=None, base=None, base_q=None, iterations=3000
) -> tuple[Plan, float]:
    """Continuous D-optimal time shares of S (multiplicative algorithm), rounded to runs.

    Returns:
        The rounded plan and the continuous optimum's log det S (an upper bound on log det
        S for any plan within the budget when `base` is none).
    """
    P = info.shape[1]
    S0 = np.zeros((P, P)) if base is None else base
    cost = np.asarray(cost, float)
    rate = info / cost[:, None, None]  # information per second
    w = np.full(len(info), 1.0 / len(info))
    for _ in range(iterations):
        M = S0 + budget * np.einsum("i,ipq->pq", w, rate)
        d = budget * np.einsum("pq,iqp->i", np.linalg.inv(M), rate)
        w = w * d / max(float(w @ d), 1e-300)
    bound = logdet(S0 + budget * np.einsum("i,ipq->pq", w, rate))
    counts = np.floor(w * budget / cost + 1e-9).astype(int)
    while counts @ cost > budget + 1e-9:  # rounding can overshoot only by float error
        counts[np.argmax(counts * cost)] -= 1
    pb = _problem(info, cost, base, q, base_q)
    counts, _ = _fill(pb, counts, budget - float(counts @ cost))
    plan = _final("relaxation", _problem(info, cost, base, q, base_q, ridge=False), counts)
    return plan, bound


def best_plan(info, cost, budget, *, q=None, base=None, base_q=None) -> tuple[Plan, dict]:
    """Both methods, and the exchange started from the rounded relaxation; the best one and
    a comparison of all three (criterion, seconds used, runs)."""
    kw = dict(q=q, base=base, base_q=base_q)
    ex = exchange(info, cost, budget, **kw)
    rel, bound = relaxation(info, cost, budget, **kw)
    both = exchange(info, cost, budget, start=rel.counts, **kw)
    both = dataclasses.replace(both, method="relaxation+exchange")
    plans = [ex, rel, both]
    best = max(plans, key=lambda p: p.logdet)
    table = {
        p.method: {"criterion": p.logdet, "seconds": p.seconds, "runs": int(p.counts.sum())}
        for p in plans
    }
    table["relaxation_bound_logdet_S"] = bound
    table["criterion"] = "2 log det S - log det (S + Q) = -log det of the fit's covariance"
    table["chosen"] = best.method
    return best, table
