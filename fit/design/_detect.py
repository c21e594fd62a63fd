"""How well the diagnosis's score test would see named candidate effects (`--effects`).

The diagnosis scores each catalogue column (an effect's amplitude leaf at its off value)
with the fitted globals and every window's initial conditions (rates and start-position
offsets) projected out: for white noise its statistic is non-central chi-square with one
degree of freedom and non-centrality theta^2 I, where I is the column's information left
once the globals and the nuisance are estimated too (a Schur complement of the joint
information, here by the fit's own `_schur`). At the diagnosis's family-wise size alpha,
Bonferroni over every column of the catalogue, the smallest amplitude it detects with
power 0.8 is then closed-form up to a one-dimensional root.
"""

import math
import statistics

import jax.numpy as jnp
import numpy as np

from .._loss import window_arrays
from .._optimise import fit_nuisance
from ..diagnose.effects import by_name, catalogue, mode_grid
from ..diagnose.score import score_candidates
from ..diagnose.stats import chi2_1_isf
from ._information import profiled_by_group

POWER = 0.8
_N = statistics.NormalDist()


def _power(delta: float, crit: float, one_sided: bool) -> float:
    c = math.sqrt(crit)
    if one_sided:
        return _N.cdf(delta - c)
    return _N.cdf(delta - c) + _N.cdf(-delta - c)


def detectable_delta(crit: float, one_sided: bool, power: float = POWER) -> float:
    """The non-centrality root delta = theta sqrt(I) at which the test has `power`."""
    lo, hi = 0.0, 50.0
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if _power(mid, crit, one_sided) < power else (lo, mid)
    return 0.5 * (lo + hi)


def _column_information(prob, u, V, W, cands, weights):
    """Per column: information left after the globals and nuisance, weighted runs."""
    V4 = np.concatenate([V, np.zeros((V.shape[0], 2))], axis=1)
    r, A, B, E, ok, col_meta = score_candidates(cands, prob, u, V4, W, log=lambda *_: None)
    A, B, E = (np.asarray(x) for x in (A, B, E))
    P = A.shape[2]
    per_run = profiled_by_group(np.concatenate([A, E], axis=2), B, W.run, len(W.run_ids))
    M = np.einsum("r,rpq->pq", weights, per_run)
    Maa, Mae, Mee = M[:P, :P], M[:P, P:], M[P:, P:]
    info = np.diag(Mee) - np.einsum("pj,pq,qj->j", Mae, np.linalg.pinv(Maa), Mae)
    return np.maximum(info, 0.0), col_meta


def detectability(names, *, prob, u, sim, counts, prep, size, rate, log) -> dict:
    """The smallest amplitude of each named effect that the score test would detect with
    power 0.8 at family-wise size `size`, for the plan and for the data in hand."""

    model, _ = prob.build(jnp.asarray(u))
    f = [r.frequency_hz for r in prep.dataset.runs]
    grid = mode_grid(min(f), max(f), rate)
    full = catalogue(model, height=prep.height, grid=grid, fitted_keys=prep.spec.parameters)
    n_cols = sum(c.n_columns for c in full)
    crit_two, crit_one = chi2_1_isf(size / n_cols), chi2_1_isf(2 * size / n_cols)
    cands = [by_name(full, n) for n in names]
    log(f"score-test detectability of {', '.join(names)} ...")
    V_hand = fit_nuisance(prob, jnp.asarray(u), prep.W_fit.rate0.copy(), window_arrays(prep.W_fit))
    sets = {
        "plan": (sim.V, sim.W, np.asarray(counts, float)),
        "in_hand": (V_hand, prep.W_fit, np.ones(len(prep.W_fit.run_ids))),
    }
    out = {
        "size": size,
        "power": POWER,
        "columns_in_catalogue": n_cols,
        "critical_two_sided": crit_two,
        "critical_one_sided": crit_one,
        "effects": {},
    }
    for key, (V, W, w) in sets.items():
        info, meta = _column_information(prob, u, V, W, cands, w)
        for info_j, (c, g) in zip(info, meta):
            one = c.amplitude.one_sided
            d = detectable_delta(crit_one if one else crit_two, one)
            e = out["effects"].setdefault(
                c.name, {"leaf": c.amplitude.name, "unit": c.amplitude.unit, "columns": []}
            )
            amp = d / math.sqrt(info_j) if info_j > 0 else None
            e["columns"].append(
                {
                    "design": key,
                    "grid_hz": g,
                    "information": float(info_j),
                    "detectable_amplitude": amp,
                }
            )
    for e in out["effects"].values():
        for key in sets:
            amps = [
                c["detectable_amplitude"]
                for c in e["columns"]
                if c["design"] == key and c["detectable_amplitude"] is not None
            ]
            e[f"{key}_detectable"] = min(amps) if amps else None
    return out
