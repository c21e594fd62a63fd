"""Levenberg-Marquardt over global parameters plus per-window nuisance rates.

The Jacobian is block-arrow shaped: every window depends on the P global parameters and on
its own two initial rates only. Forward mode gives each window's (P + 2) columns in one
vmapped jvp pass, and the nuisance blocks are eliminated by a Schur complement, so one
iteration costs about (P + 2) forward solves whatever the number of windows. (A generic
dense Levenberg-Marquardt, such as optimistix's, would need P + 2K forward-mode columns, each
through every window.) The result carries the Gauss-Newton covariance of the globals with
the nuisance rates marginalised, which is what standard errors need.

Numerical failures end in a result, never in a LinAlgError: every inverse of a normal matrix
is a pseudo-inverse by eigen-decomposition in which eigenvalues below `1 / COND_MAX` of the
largest count as zero (`psd_pinv`). A direction of the globals the data do not fix (a
parameter with no influence, one pinned at its bound, two that trade off exactly) then gets
no step and no finite variance, and `Covariance` says which parameters it involves.
"""

import dataclasses
import math
import time

import jax.numpy as jnp
import numpy as np

from ._loss import linearize, residuals

COND_MAX = 1e12  # condition number beyond which a normal matrix counts as singular
NULL_LOADING = 1e-4  # a parameter is not identified if this much of it lies in the null space


class FitFailed(RuntimeError):
    """The model could not be simulated, or its Jacobian is not finite, at the start."""


def psd_pinv(M: np.ndarray, cond_max: float = COND_MAX):
    """Pseudo-inverse of symmetric positive semi-definite matrices (batched on the leading
    axes) by eigen-decomposition; eigenvalues <= max eigenvalue / cond_max count as zero.

    Returns:
        (pinv, null): the pseudo-inverse, and a boolean mask (..., n) of the eigenvectors
        treated as null, with the eigenvectors themselves as a third item.
    """
    M = 0.5 * (M + np.swapaxes(M, -1, -2))
    w, Q = np.linalg.eigh(M)
    top = np.max(np.abs(w), axis=-1, keepdims=True)
    null = w <= top / cond_max
    winv = np.where(null, 0.0, 1.0 / np.where(null, 1.0, w))
    return np.einsum("...ij,...j,...kj->...ik", Q, winv, Q), null, Q


NO_COVARIANCE = "the Jacobian at the end of the fit is not finite: no covariance"


@dataclasses.dataclass
class Covariance:
    """How far the final normal matrix of the globals can be inverted.

    Attributes:
        ok: False when the Jacobian at the end is not finite (no covariance at all).
        condition: largest over smallest eigenvalue (inf when singular).
        not_identified: indices of globals with a share > NULL_LOADING in the null space.
        reason: one sentence for the report ('' when every parameter is identified).
    """

    ok: bool
    condition: float
    not_identified: list
    reason: str

    def to_json(self, names) -> dict:
        return {
            "condition_number": self.condition if math.isfinite(self.condition) else None,
            "singular_threshold": COND_MAX,
            "not_identified": [names[i] for i in self.not_identified],
            "reason": self.reason or None,
        }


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
    covariance: Covariance = dataclasses.field(
        default_factory=lambda: Covariance(True, 1.0, [], "")
    )
    # the residual and its Jacobians at the end, (r, A, B), for tests of further globals at
    # the fitted point (`fit._offsets`); None when not finite
    final: tuple | None = dataclasses.field(default=None, repr=False)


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
    Bl = BtB + lam * np.einsum("ki,ij->kij", Dl, np.eye(nb))
    Binv, _, _ = psd_pinv(Bl)
    S = AtA.sum(0) - np.einsum("kpi,kij,kqj->pq", AtB, Binv, AtB)
    g = Atr.sum(0) - np.einsum("kpi,kij,kj->p", AtB, Binv, Btr)
    Dg = np.maximum(np.diag(AtA.sum(0)), 1e-30)
    return S + lam * np.diag(Dg) + 1e-14 * np.trace(S) / P * np.eye(P), g, Binv


def _step(blocks, lam):
    AtA, AtB, BtB, Atr, Btr = blocks
    S, g, Binv = _schur(blocks, lam)
    du = -psd_pinv(S)[0] @ g
    dV = -np.einsum("kij,kj->ki", Binv, Btr + np.einsum("kpi,p->ki", AtB, du))
    return du, dV


class _Residual:
    """The residual r(u, V) and its linearisation, with `linear` (K, m, Q) columns of
    further globals that enter it linearly (`fit._offsets`: the sensors' offsets): u then
    holds the problem's P globals followed by their Q coefficients."""

    def __init__(self, prob, W, linear=None):
        self.prob, self.W, self.linear = prob, W, linear
        self.Q = 0 if linear is None else int(linear.shape[-1])

    def _split(self, u):
        """(the problem's globals, the linear coefficients) of u."""
        u = jnp.asarray(u)
        P = u.shape[0] - self.Q
        return u[:P], np.asarray(u[P:])

    def params(self, u):
        return np.asarray(self.prob.to_params(self._split(u)[0]))

    def residuals(self, u, V):
        g, c = self._split(u)
        r, ok = (np.asarray(x) for x in residuals(self.prob, g, V, self.W))
        if self.Q:
            r = r + self.linear @ c
        return r, ok

    def linearize(self, u, V, known=None):
        """(r, A, B, ok) at (u, V); `known`: (r, ok) there from `residuals`, so that only
        the Jacobians are solved for."""
        g, c = self._split(u)
        if known is not None:
            r, ok = known
            A, B = (np.asarray(x) for x in linearize(self.prob, g, V, self.W, known)[1:3])
        else:
            r, A, B, ok = (np.asarray(x) for x in linearize(self.prob, g, V, self.W))
            if self.Q:
                r = r + self.linear @ c
        if self.Q:
            A = np.concatenate([A, self.linear], axis=2)
        return r, A, B, ok


def levenberg_marquardt(
    prob,
    W,
    state: LMState,
    *,
    max_iterations: int,
    tolerance: float,
    progress=None,
    checkpoint=None,
    linear=None,
) -> LMResult:
    """Minimise 1/2 |r|^2 over (u, V) from `state`; Ctrl-C writes `checkpoint` and re-raises.

    Arguments:
        prob: the `Problem`.
        W: window arrays (see `window_arrays`).
        state: starting point (fresh or resumed from a checkpoint).
        progress: called with (iteration, cost, lam, params) after each iteration.
        checkpoint: called with the state's JSON document after each accepted step (and on
            Ctrl-C), to keep a checkpoint.
        linear: (K, m, Q) columns of further globals entering the weighted residual
            linearly (the sensors' offsets, `fit._offsets`); `state.u` then ends with their
            Q coefficients, and the covariances cover all P + Q globals.
    """
    t0 = time.perf_counter()
    fn = _Residual(prob, W, linear)
    u, V = jnp.asarray(state.u), jnp.asarray(state.V)
    r, A, B, ok = fn.linearize(u, V)
    known = (r, ok)  # the residual at (u, V), for the Jacobians there
    if not ok.all():
        bad = np.flatnonzero(~ok).tolist()
        raise FitFailed(f"the model could not be simulated in windows {bad[:5]} at the start")
    if not _finite(r, A, B):
        raise FitFailed("the residuals or their Jacobian are not finite at the start")
    cost = 0.5 * float(np.sum(r * r))
    state.cost = cost
    lam = state.lam
    converged, reason = False, "max_iterations reached"
    try:
        while state.iteration < max_iterations:
            accepted, du, un, Vn, cn, lam, known_n = _damped_step(
                fn, _blocks(r, A, B), u, V, cost=cost, lam=lam
            )
            if not accepted:
                converged, reason = True, "no further decrease (damping exhausted)"
                break
            rel = (cost - cn) / max(cost, 1e-300)
            lam = max(lam / 3.0, 1e-9)
            u, V = jnp.asarray(un), jnp.asarray(Vn)
            cost, known = cn, known_n
            state.iteration += 1
            state.u, state.V, state.lam, state.cost = np.asarray(u), np.asarray(V), lam, cost
            state.history.append({"iteration": state.iteration, "cost": cost, "lam": lam})
            if checkpoint is not None:
                checkpoint(state.to_json())
            if progress is not None:
                progress(state.iteration, cost, lam, fn.params(u))
            small_step = float(np.max(np.abs(du))) < 1e-6
            if rel < tolerance or small_step:
                converged = True
                reason = (
                    "relative cost decrease below tolerance"
                    if rel < tolerance
                    else "step below 1e-6"
                )
                break
            r, A, B, ok = fn.linearize(u, V, known)
            if not _finite(r, A, B):
                converged = False
                reason = f"the Jacobian is not finite after iteration {state.iteration}"
                break
    except KeyboardInterrupt:
        if checkpoint is not None:
            checkpoint(state.to_json())
        raise
    return _result(fn, state, u, V, known, converged=converged, reason=reason, t0=t0)


def _damped_step(fn: _Residual, blocks, u, V, *, cost: float, lam: float):
    """The Levenberg-Marquardt step from (u, V), the damping raised fourfold until the cost
    falls (at most 12 tries): (accepted, du, u_new, V_new, cost_new, lam, (r_new, ok_new))."""
    for _ in range(12):
        du, dV = _step(blocks, lam)
        un, Vn = np.asarray(u) + du, np.asarray(V) + dV
        rn, okn = fn.residuals(jnp.asarray(un), jnp.asarray(Vn))
        cn = 0.5 * float(np.sum(rn * rn)) if okn.all() else math.inf
        if cn < cost:
            return True, du, un, Vn, cn, lam, (rn, okn)
        lam *= 4.0
    return False, du, un, Vn, cn, lam, (rn, okn)


def _result(fn: _Residual, state: LMState, u, V, known, *, converged: bool, reason: str,
            t0: float):
    """The `LMResult` at the end: residual variance, covariances, how it ended; `known`:
    the residual (r, ok) at (u, V)."""
    r, A, B, ok = fn.linearize(u, V, known)
    n = int(np.sum(np.asarray(fn.W["mask"])))
    K, P = V.shape[0], u.shape[0]
    dof = max(n - P - V.shape[1] * K, 1)
    sigma2 = float(np.sum(r * r)) / dof
    finite = _finite(r, A, B)
    cov, cov_robust, covariance = _covariance(_blocks(r, A, B), sigma2, K, finite)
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
        covariance=covariance,
        final=(r, A, B) if finite else None,
    )


def _finite(*arrays) -> bool:
    return all(bool(np.isfinite(a).all()) for a in arrays)


def _covariance(blocks, sigma2, K, finite):
    """Gauss-Newton and window-clustered sandwich covariances of the globals, by pseudo-
    inverse: directions the data do not fix get no variance, and the parameters they
    involve are listed as not identified (their standard errors do not exist)."""
    P = blocks[0].shape[1]
    if not finite:
        nan = np.full((P, P), np.nan)
        return nan, nan, Covariance(False, math.inf, list(range(P)), NO_COVARIANCE)
    S0, _, Binv = _schur(blocks, 0.0)
    S0inv, null, Q = psd_pinv(S0)
    w = np.linalg.eigvalsh(0.5 * (S0 + S0.T))
    condition = float(w[-1] / w[0]) if w[0] > 0 else math.inf
    loading = np.sum(Q[:, null] ** 2, axis=1)
    bad = [int(i) for i in np.flatnonzero(loading > NULL_LOADING)]
    reason = (
        f"the normal matrix is singular (condition {condition:.3g} > {COND_MAX:g}): the data"
        " do not fix these parameters (no influence, pinned at a bound, or traded off"
        " exactly against another)"
        if bad
        else ""
    )
    # Residuals within a window are correlated whenever the model is wrong (not just noisy),
    # which the Gauss-Newton covariance ignores; a sandwich estimate clustered by window
    # (each window's profiled score g_k) does not. Small-sample factor K / (K - P).
    _, AtB, _, Atr, Btr = blocks
    g = Atr - np.einsum("kpi,kij,kj->kp", AtB, Binv, Btr)
    meat = np.einsum("kp,kq->pq", g, g) * K / max(K - P, 1)
    return sigma2 * S0inv, S0inv @ meat @ S0inv, Covariance(True, condition, bad, reason)


NUISANCE_RTOL = 1e-9  # fit_nuisance stops once an iteration lowers the cost less than this


def fit_nuisance(prob, u, V, W, *, iterations: int = 8) -> np.ndarray:
    """Refine only the per-window initial rates with the globals fixed (held-out windows):
    at most `iterations` damped Gauss-Newton steps per window, ending early once no window
    improves or the summed cost falls by less than NUISANCE_RTOL of itself (what is left is
    rounding: on the diagnosis's refits, 5-10 further iterations moved it by 1e-11).

    The windows are independent and the damping is fixed, so a window whose step failed
    would take the very same step again: only the windows that improved in the last
    iteration are linearised and tried again (the result is the one every window's
    iteration gives, bit for bit, at a fraction of the solves once most have settled)."""
    u = jnp.asarray(u)
    V = np.array(V, dtype=float)
    lam = 1e-3
    act = np.arange(V.shape[0])  # the windows still improving
    r, A, B, ok = (np.asarray(x) for x in linearize(prob, u, jnp.asarray(V), W))
    cost_k = 0.5 * np.sum(r * r, axis=1)
    for _ in range(iterations):
        BtB = np.einsum("kmp,kmq->kpq", B, B)
        Btr = np.einsum("kmp,km->kp", B, r)
        D = np.maximum(np.einsum("kii->ki", BtB), 1e-30)
        eye = np.eye(BtB.shape[-1])
        if not _finite(BtB, Btr):
            break
        Minv, _, _ = psd_pinv(BtB + lam * np.einsum("ki,ij->kij", D, eye))
        Vn = V[act] - np.einsum("kij,kj->ki", Minv, Btr)
        Wn = _take(W, act)
        rn, okn = (np.asarray(x) for x in residuals(prob, u, jnp.asarray(Vn), Wn))
        cn = 0.5 * np.sum(rn * rn, axis=1)
        better = okn & (cn < cost_k[act])
        before = float(np.sum(cost_k))
        V[act[better]] = Vn[better]
        cost_k[act[better]] = cn[better]
        if not better.any() or before - float(np.sum(cost_k)) <= NUISANCE_RTOL * before:
            break
        act = act[better]
        r, A, B, ok = (np.asarray(x) for x in linearize(
            prob, u, jnp.asarray(V[act]), _take(Wn, np.flatnonzero(better)),
            (rn[better], okn[better])))
    return V


def _take(W: dict, idx: np.ndarray) -> dict:
    """The windows `idx` of window arrays (all of them when idx is every index in order)."""
    n = next(iter(W.values())).shape[0]
    if idx.size == n and np.array_equal(idx, np.arange(n)):
        return W
    return {k: np.asarray(v)[idx] for k, v in W.items()}
