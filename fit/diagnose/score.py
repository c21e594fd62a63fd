"""The score pass: residual Jacobians w.r.t. globals, nuisance rates, initial positions and
the candidates' amplitude leaves (linear, at their off values), by forward mode; the
candidates' score statistics, their ranking and the order of the refits."""

from __future__ import annotations

import dataclasses
import math
import time

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from pantojax import model_leaf

from .._loss import (
    _chunked,
    _forward,
    _map,
    _resolve,
    weighed_jacfwd,
    window_arrays,
    window_residual,
)
from .._stats import chi2_sf
from .._threads import thread_map
from .._windows import WindowSet
from . import effects as _effects
from .baseline import fixed_model
from .stats import chi2_1_isf


def _set_leaves(base, setters, offs, theta):
    i = 0
    for j, (key, shape) in enumerate(setters):
        n = int(np.prod(shape)) if shape else 1
        val = offs[j] + jnp.reshape(theta[i : i + n], shape)
        base = eqx.tree_at(_resolve(key), base, val)
        i += n
    return base


def _score_one(vw, pu):
    """One window's residual and its Jacobians w.r.t. the globals, the nuisance and the
    candidate columns (`pu`: problem, u, theta, static setters, their off values). The off
    values are an argument, not constants: one program per structure whatever the fitted
    values are, and the persistent cache's key does not move with them."""
    prob, u, theta, setters, offs = pu
    v, w = vw
    fwd = _forward(prob)

    def f(uu, vv, th):
        p2 = eqx.tree_at(lambda p: p.base, prob, _set_leaves(prob.base, setters, offs, th))
        return window_residual(p2, uu, vv, w, fwd)

    r, (A, B, E), ok = weighed_jacfwd(f, (0, 1, 2))(u, v, theta)
    return r, A, B, E, ok


@eqx.filter_jit
def _score_lin(prob, u, theta, setters, offs, V, W):
    return _map(lambda v, w: _score_one((v, w), (prob, u, theta, setters, offs)), V, W)


def score_jacobians(prob, u, V, W: WindowSet, setters):
    """r (K, m), A = dr/du (K, m, P), B = dr/dV (K, m, N: rates, start-position offsets),
    E = dr/dtheta (K, m, J: every candidate column at its off value), ok (K,)."""
    n_theta = sum(int(np.prod(s)) if s else 1 for _, s, _ in setters)
    theta = jnp.zeros((n_theta,))
    offs = tuple(jnp.asarray(float(o)) for _, _, o in setters)
    setters = tuple((k, tuple(s)) for k, s, _ in setters)

    def fn(p, uu, Vc, Wc):
        return _score_lin(p, uu, theta, setters, offs, Vc, Wc)

    # spread over the host's devices like the fit's own window programs
    return _chunked(fn, prob, u, V, window_arrays(W), one=_score_one,
                    shared=(prob, jnp.asarray(u), theta, setters, offs))


def _orth(X, tol=1e-10):
    """Orthonormal basis of X's columns (rank-revealing SVD)."""
    if X.shape[1] == 0:
        return X
    U, s, _ = np.linalg.svd(X, full_matrices=False)
    keep = s > tol * max(s[0], 1e-300)
    return U[:, keep]


def project(r, A, B, E, n_samples):
    """Residual and candidate columns with the globals (A) and every window's initial
    conditions (B: rates and start-position offsets) projected out; all already whitened.

    Returns:
        rt (K, m), Et (K, m, J): projected; dof: residual degrees of freedom.
    """
    K, m = r.shape
    At, Et, rt = np.empty_like(A), np.empty_like(E), np.empty_like(r)
    nuis = 0
    for k in range(K):
        Q = _orth(B[k])
        nuis += Q.shape[1]
        At[k] = A[k] - Q @ (Q.T @ A[k])
        Et[k] = E[k] - Q @ (Q.T @ E[k])
        rt[k] = r[k] - Q @ (Q.T @ r[k])
    Ag = _orth(At.reshape(K * m, -1))
    Ef = Et.reshape(K * m, -1)
    Ef = Ef - Ag @ (Ag.T @ Ef)
    rf = rt.reshape(-1)
    rf = rf - Ag @ (Ag.T @ rf)
    dof = n_samples - nuis - Ag.shape[1]
    return rf.reshape(K, m), Ef.reshape(K, m, -1), max(dof, 1)


# Grid columns of one banked candidate per solve. The score pass's cost per step grows with
# the states times the tangents, and its step count with the most demanding effect in it:
# on 16 windows of the shipped sweep one solve of all 63 columns took 54 s, the same columns
# in solves of four grid values each (and one of the candidates without a grid) 8.0 s
# (benchmarks/README_diagnose.md, "Cost").
SCORE_GROUP = 4


def _groups(cands):
    """The solves of the score pass: every candidate without a frequency grid together (less
    those with `own_solve`, each solved alone), then each banked candidate in chunks of
    SCORE_GROUP neighbouring grid values (the last chunk padded by repeating its last value,
    so that every chunk of a family has one shape and one compilation). Returns
    [(candidates, [(column, (candidate, grid value)) or None for a padding column, ...]),
    ...] with the columns numbered in catalogue order."""
    plain, banked, col = [], [], 0
    plain_cols = []
    for c in cands:
        if c.own_solve and not c.grid:
            banked.append(([c], [(col, (c, None))]))
            col += 1
            continue
        if c.is_model_leaf or not c.grid:
            plain.append(c)
            plain_cols.append((col, (c, None)))
            col += 1
            continue
        grid = tuple(c.grid)
        for i in range(0, len(grid), SCORE_GROUP):
            chunk = grid[i : i + SCORE_GROUP]
            pad = (chunk[-1],) * (min(SCORE_GROUP, len(grid)) - len(chunk))
            cols = [(col + j, (c, g)) for j, g in enumerate(chunk)] + [None] * len(pad)
            banked.append(([dataclasses.replace(c, grid=chunk + pad)], cols))
            col += len(chunk)
    groups = ([(plain, plain_cols)] if plain else []) + banked
    return groups or [([], [])]


def _bank_setters(cands, model, effects0):
    effects = list(effects0)
    setters = []
    for c in cands:
        if c.is_model_leaf:
            setters.append((c.amplitude.key, (), float(model_leaf(model, c.amplitude.key))))
        else:
            slot = len(effects)
            eff = c.bank()
            effects.append(eff)
            shape = tuple(jnp.shape(getattr(eff, c.amplitude.key.split(".")[-1])))
            setters.append((c.amplitude.at(slot), shape, c.amplitude.off))
    return setters, tuple(effects)


def score_candidates(cands, base_prob, u, V, W, log=print):
    """Forward-mode passes over every window at the fitted baseline: the residual and its
    Jacobians w.r.t. the baseline's fitted leaves (A), the windows' nuisance (B: rates and
    start-position offsets) and every candidate column (E, each amplitude leaf at its off
    value), in the solves of `_groups` (r, A, B from the first).

    Returns:
        r, A, B, E, ok (see `score_jacobians`; ok from the solve that gives r, A and B: a
        candidate's solve that did not finish in a window leaves its columns zero there) and
        one (candidate, grid value) per column.
    """
    model, effects0 = fixed_model(base_prob, u)
    groups = _groups(cands)
    n_cols = sum(c is not None for _, cols in groups for c in cols)
    col_meta = [None] * n_cols
    t0 = time.perf_counter()
    log(f"score test: {n_cols} columns over {W.n_windows} windows in {len(groups)} solves ...")

    def solve(group):
        setters, effects = _bank_setters(group, model, effects0)
        prob = eqx.tree_at(lambda p: p.base, base_prob, (model, effects))
        options = _effects.stiff_options(prob.options, group)
        if options is not prob.options:
            prob = dataclasses.replace(prob, options=options)
        return score_jacobians(prob, u, V, W, setters)

    solved = thread_map(solve, [g for g, _ in groups])
    r = A = B = E = ok = None
    for (group, cols), (rg, Ag, Bg, Eg, okg) in zip(groups, solved):
        okg = np.asarray(okg)
        if r is None:  # the residual and its nuisance columns: from the first solve
            r, A, B, ok = rg, Ag, Bg, okg.copy()
            E = np.zeros(Eg.shape[:2] + (n_cols,))
        elif not okg.all():
            # a candidate's own solve that did not finish in some windows (where the
            # residual's did): its columns are scored on the other windows
            bad = ~okg
            runs = sorted({W.run_ids[W.run[k]] for k in np.flatnonzero(bad)})
            log(f"  {', '.join(sorted({c.name for c in group}))}: the solve did not finish in"
                f" {int(bad.sum())} windows (runs {', '.join(runs)}); scored on the others")
            Eg = np.where(bad[:, None, None], 0.0, np.asarray(Eg))
        for j, c in enumerate(cols):
            if c is not None:
                E[:, :, c[0]] = Eg[:, :, j]
                col_meta[c[0]] = c[1]
    log(f"  done in {time.perf_counter() - t0:.0f} s")
    return r, A, B, E, ok, col_meta


def column_stats(rt, Et, dof, col_meta, alpha):
    cols = []
    with np.errstate(over="ignore", invalid="ignore"):  # a blown-up column: `finite` below
        H = np.einsum("kmj,kmj->j", Et, Et)
        g = np.einsum("kmj,km->j", Et, rt)
    sigma2 = float(np.sum(rt * rt)) / dof
    n_cols = len(col_meta)
    crit_two = chi2_1_isf(alpha / n_cols)
    crit_one = chi2_1_isf(2 * alpha / n_cols)
    for j, (c, gval) in enumerate(col_meta):
        Hj, gj = float(H[j]), float(g[j])
        # a column whose tangent solve blew up (finite states, overflowing derivatives) is
        # no evidence: it scores 0, not a huge or undefined score that would be refitted
        finite = math.isfinite(Hj) and math.isfinite(gj)
        S = theta = 0.0
        if finite and Hj > 1e-300:
            S = (gj / math.sqrt(Hj)) ** 2 / max(sigma2, 1e-300)  # g^2 / H, no overflow
            theta = -gj / Hj
            if not (math.isfinite(S) and math.isfinite(theta)):
                finite, S, theta = False, 0.0, 0.0
        admissible = (theta > 0) or not c.amplitude.one_sided
        if c.amplitude.one_sided:
            p = 0.5 * chi2_sf(S, 1) if admissible else 1.0
            crit = crit_one
        else:
            p = chi2_sf(S, 1)
            crit = crit_two
        cols.append(
            {
                "effect": c.name,
                "column": j,
                "grid_value": gval,
                "score": S,
                "p_value": p,
                "critical": crit,
                "significant": bool(admissible and S > crit),
                "admissible": bool(admissible),
                "one_step_leaf": c.amplitude.off + theta,
                "one_step_value": c.amplitude.physical(c.amplitude.off + theta),
                "rss_reduction_first_order": S * sigma2,
                "finite": finite,
            }
        )
    return cols, sigma2


def rank_families(cols, cands):
    fam = {}
    for col in cols:
        name = col["effect"]
        best = fam.get(name)
        key = col["score"] if col["admissible"] else -1.0
        if best is None or key > (best["score"] if best["admissible"] else -1.0):
            fam[name] = col
    order = {c.name: i for i, c in enumerate(cands)}
    ranked = sorted(
        fam.values(),
        key=lambda c: (-(c["score"] if c["admissible"] else -1.0), order[c["effect"]]),
    )
    return ranked


def refit_order(ranked, Et, top_k, cos_max=0.99, nonlinear=()):
    """The significant candidates to refit, best score first, at most `top_k`, skipping one
    whose projected column is within `cos_max` (|cosine|) of a candidate already taken: the
    score test cannot tell them apart, the held-out runs would judge the same direction twice
    (a ram delay and a time-base error over windows that start at the same time) and leave
    no room for a distinct candidate.

    A significant candidate named in `nonlinear` is refitted beyond `top_k` too: its effect
    is far from linear in its parameters (a true stop), so its score, a first-order test at
    the configured law, understates it (a stop 30 x stiffer than the config's ranked sixth
    at the first step; refitted beside impact damping at the second, it removed 0.97 of the
    excess; docs/diagnose.md)."""
    X = Et.reshape(-1, Et.shape[-1])
    norm = np.sqrt(np.einsum("ij,ij->j", X, X)) + 1e-300
    picked = []
    for col in ranked:
        if not col["significant"]:
            continue
        j = col["column"]
        if any(abs(float(X[:, j] @ X[:, p["column"]])) >= cos_max * norm[j] * norm[p["column"]]
               for p in picked):
            continue
        picked.append(col)
        if len(picked) == top_k:
            break
    taken = {p["effect"] for p in picked}
    picked += [c for c in ranked
               if c["significant"] and c["effect"] in nonlinear and c["effect"] not in taken]
    return picked
