"""Levenberg-Marquardt over global parameters plus per-window nuisance rates.

The Jacobian is block-arrow shaped: every window depends on the P global parameters and on
its own two initial rates only. Forward mode gives each window's (P + 2) columns in one
vmapped jvp pass, and the nuisance blocks are eliminated by a Schur complement, so one
iteration costs about (P + 2) forward solves whatever the number of windows. (A generic
dense Levenberg-Marquardt, such as optimistix's, would need P + 2K forward-mode columns, each
through every window.) The result carries the Gauss-Newton covariance of the globals with
the nuisance rates marginalised, which is what standard errors need.
"""

import dataclasses
import math
import time

import jax.numpy as jnp
import numpy as np

from ._loss import linearize, residuals


class FitFailed(RuntimeError):
    """The model could not be simulated at the starting point."""


@dataclasses.dataclass
class LMState:
    u: np.ndarray
    V: np.ndarray
    lam: float
    iteration: int
    cost: float
    history: list

    def to_json(self) -> dict:
        return {
            "u": self.u.tolist(),
            "V": self.V.tolist(),
            "lam": self.lam,
            "iteration": self.iteration,
            "cost": self.cost,
            "history": self.history,
        }

    @classmethod
    def from_json(cls, d) -> "LMState":
        return cls(
            u=np.asarray(d["u"], dtype=float),
            V=np.asarray(d["V"], dtype=float),
            lam=float(d["lam"]),
            iteration=int(d["iteration"]),
            cost=float(d["cost"]),
            history=list(d["history"]),
        )


@dataclasses.dataclass
class LMResult:
    state: LMState
    cov_u: np.ndarray  # (P, P) Gauss-Newton covariance of u (nuisance marginalised)
    cov_u_robust: np.ndarray  # (P, P) sandwich covariance, clustered by window
    sigma2: float  # residual variance per weighted sample
    dof: int
    converged: bool
    reason: str
    n_iterations: int
    seconds: float


def _blocks(r, A, B):
    AtA = np.einsum("kmp,kmq->kpq", A, A)
    AtB = np.einsum("kmp,kmq->kpq", A, B)
    BtB = np.einsum("kmp,kmq->kpq", B, B)
    Atr = np.einsum("kmp,km->kp", A, r)
    Btr = np.einsum("kmp,km->kp", B, r)
    return AtA, AtB, BtB, Atr, Btr


def _schur(blocks, lam):
    AtA, AtB, BtB, Atr, Btr = blocks
    P = AtA.shape[1]
    Dl = np.maximum(np.einsum("kii->ki", BtB), 1e-30)
    nb = BtB.shape[-1]
    Bl = BtB + lam * np.einsum("ki,ij->kij", Dl, np.eye(nb)) + 1e-30 * np.eye(nb)
    Binv = np.linalg.inv(Bl)
    S = AtA.sum(0) - np.einsum("kpi,kij,kqj->pq", AtB, Binv, AtB)
    g = Atr.sum(0) - np.einsum("kpi,kij,kj->p", AtB, Binv, Btr)
    Dg = np.maximum(np.diag(AtA.sum(0)), 1e-30)
    return S + lam * np.diag(Dg) + 1e-14 * np.trace(S) / P * np.eye(P), g, Binv


def _step(blocks, lam):
    AtA, AtB, BtB, Atr, Btr = blocks
    S, g, Binv = _schur(blocks, lam)
    du = -np.linalg.solve(S, g)
    dV = -np.einsum("kij,kj->ki", Binv, Btr + np.einsum("kpi,p->ki", AtB, du))
    return du, dV


def levenberg_marquardt(
    prob,
    W,
    state: LMState,
    *,
    max_iterations: int,
    tolerance: float,
    progress=None,
    checkpoint=None,
) -> LMResult:
    """Minimise 1/2 |r|^2 over (u, V) from `state`; Ctrl-C writes `checkpoint` and re-raises.

    Arguments:
        prob: the `Problem`.
        W: window arrays (see `window_arrays`).
        state: starting point (fresh or resumed from a checkpoint).
        progress: called with (iteration, cost, lam, params) after each iteration.
        checkpoint: called with the state's JSON document after each accepted step (and on
            Ctrl-C), to keep a checkpoint.
    """
    t0 = time.perf_counter()
    u, V = jnp.asarray(state.u), jnp.asarray(state.V)
    r, A, B, ok = (np.asarray(x) for x in linearize(prob, u, V, W))
    if not ok.all():
        bad = np.flatnonzero(~ok).tolist()
        raise FitFailed(f"the model could not be simulated in windows {bad[:5]} at the start")
    cost = 0.5 * float(np.sum(r * r))
    state.cost = cost
    lam = state.lam
    converged, reason = False, "max_iterations reached"
    try:
        while state.iteration < max_iterations:
            blocks = _blocks(r, A, B)
            accepted = False
            for _ in range(12):
                du, dV = _step(blocks, lam)
                un, Vn = np.asarray(u) + du, np.asarray(V) + dV
                rn, okn = residuals(prob, jnp.asarray(un), jnp.asarray(Vn), W)
                rn, okn = np.asarray(rn), np.asarray(okn)
                cn = 0.5 * float(np.sum(rn * rn)) if okn.all() else math.inf
                if cn < cost:
                    accepted = True
                    break
                lam *= 4.0
            if not accepted:
                converged, reason = True, "no further decrease (damping exhausted)"
                break
            rel = (cost - cn) / max(cost, 1e-300)
            lam = max(lam / 3.0, 1e-9)
            u, V = jnp.asarray(un), jnp.asarray(Vn)
            cost = cn
            state.iteration += 1
            state.u, state.V, state.lam, state.cost = np.asarray(u), np.asarray(V), lam, cost
            state.history.append({"iteration": state.iteration, "cost": cost, "lam": lam})
            if checkpoint is not None:
                checkpoint(state.to_json())
            if progress is not None:
                progress(state.iteration, cost, lam, np.asarray(prob.to_params(u)))
            small_step = float(np.max(np.abs(du))) < 1e-6
            if rel < tolerance or small_step:
                converged = True
                reason = (
                    "relative cost decrease below tolerance"
                    if rel < tolerance
                    else "step below 1e-6"
                )
                break
            r, A, B, ok = (np.asarray(x) for x in linearize(prob, u, V, W))
    except KeyboardInterrupt:
        if checkpoint is not None:
            checkpoint(state.to_json())
        raise
    r, A, B, ok = (np.asarray(x) for x in linearize(prob, u, V, W))
    blocks = _blocks(r, A, B)
    S0, _, Binv = _schur(blocks, 0.0)
    n = int(np.sum(np.asarray(W["mask"])))
    K, P = V.shape[0], u.shape[0]
    dof = max(n - P - V.shape[1] * K, 1)
    sigma2 = float(np.sum(r * r)) / dof
    S0inv = np.linalg.pinv(S0)
    cov = sigma2 * S0inv
    # Residuals within a window are correlated whenever the model is wrong (not just noisy),
    # which the Gauss-Newton covariance ignores; a sandwich estimate clustered by window
    # (each window's profiled score g_k) does not. Small-sample factor K / (K - P).
    _, AtB, _, Atr, Btr = blocks
    g = Atr - np.einsum("kpi,kij,kj->kp", AtB, Binv, Btr)
    meat = np.einsum("kp,kq->pq", g, g) * K / max(K - P, 1)
    cov_robust = S0inv @ meat @ S0inv
    return LMResult(
        state=state,
        cov_u=cov,
        cov_u_robust=cov_robust,
        sigma2=sigma2,
        dof=dof,
        converged=converged,
        reason=reason,
        n_iterations=state.iteration,
        seconds=time.perf_counter() - t0,
    )


def fit_nuisance(prob, u, V, W, *, iterations: int = 8) -> np.ndarray:
    """Refine only the per-window initial rates with the globals fixed (held-out windows)."""
    u = jnp.asarray(u)
    V = np.asarray(V, dtype=float)
    lam = 1e-3
    r, A, B, ok = (np.asarray(x) for x in linearize(prob, u, jnp.asarray(V), W))
    cost_k = 0.5 * np.sum(r * r, axis=1)
    for _ in range(iterations):
        BtB = np.einsum("kmp,kmq->kpq", B, B)
        Btr = np.einsum("kmp,km->kp", B, r)
        D = np.maximum(np.einsum("kii->ki", BtB), 1e-30)
        eye = np.eye(BtB.shape[-1])
        dV = -np.linalg.solve(BtB + lam * np.einsum("ki,ij->kij", D, eye), Btr[..., None])
        Vn = V + dV[..., 0]
        rn, okn = (np.asarray(x) for x in residuals(prob, u, jnp.asarray(Vn), W))
        cn = 0.5 * np.sum(rn * rn, axis=1)
        better = okn & (cn < cost_k)
        V = np.where(better[:, None], Vn, V)
        cost_k = np.where(better, cn, cost_k)
        if not better.any():
            break
        r, A, B, ok = (np.asarray(x) for x in linearize(prob, u, jnp.asarray(V), W))
    return V
