"""Constant offsets of the response sensors (`fit.artefacts: auto`, docs/diagnose.md,
"Measurement artefacts").

Channels are changes from the rig's static rest, and a recorder is zeroed there; but the
rest of a rig with Coulomb friction is any point of a band, and a transducer's zero is set
to a tenth of a millimetre at best. A constant offset of the frame or head record is a
mismatch in every window that the fit takes up with its parameters: 0.2 mm on `frame_m`
and -0.1 mm on `head_rel_m` moved K_h by -17 % on a null sweep of the independent
simulator, with nothing in the log.

An offset common to every run of a channel is one global per channel that enters the
weighted residual linearly:

1. it is tested at the fitted point by a score test whose variance is clustered by window
   (a misfit within a window is correlated), against chi-square with one degree of
   freedom per channel;
2. where it is significant, the fit is continued with the offsets as further globals
   (`levenberg_marquardt(linear=...)`);
3. they are kept only when they take at least half as large a share off the held-out
   runs' cost (their nuisance refitted) as off the fit runs' (a model error whose mean
   shift changes from run to run does not carry to other runs), at least half of the
   held-out cost itself (beside a physical effect whose static signature does carry, a
   stop or friction at the pivot, a constant would take part of that effect), and when
   the fit with them does not end at a parameter's bound.

Kept offsets are taken out of both window sets, so what follows (the evaluation, the gaps,
the figures' windows) compares the model with the corrected records. (The diagnosis, whose
candidates could each move the mean, then compares every model up to a constant per
window: `fit.diagnose.diagnosis`.)

Records that drift are already compared up to a constant per window
(`Problem.free_offsets`); offsets common to all runs are not looked for there.
"""

from __future__ import annotations

import dataclasses
import math

import jax.numpy as jnp
import numpy as np

from ._loss import residuals, window_arrays
from ._optimise import LMState, _blocks, _schur, fit_nuisance, levenberg_marquardt, psd_pinv
from ._run import at_bound, short_name
from ._stats import chi2_sf

ALPHA = 1e-3  # the score test's level
# kept when they take at least this share of what they take off the fit runs' cost off the
# held-out runs' (a sensor's offset is in every run alike) ...
TRANSFER = 0.5
# ... and at least this share of the held-out runs' cost itself: taken out only where they
# are most of what the model misses. Beside a physical effect a constant takes part of the
# effect's static signature, and that carries to other runs too: on 57 rigsim cases with
# physical effects and no offset, the transfer rule alone kept offsets of 3-240 um in 9,
# taking 13-72 % of the held-out cost; with this one, in 1 (a stiff stop, whose fit with
# the offsets ends at K_h's bound: offsets are not kept where it does)
DOMINANT = 0.5


@dataclasses.dataclass(frozen=True)
class SensorOffsets:
    """What was tested and whether the offsets were kept (`fitted.json`:
    `artefacts.sensor_offsets`)."""

    tested: bool
    kept: bool = False
    statistic: float | None = None
    p_value: float | None = None
    offsets_m: dict = dataclasses.field(default_factory=dict)  # channel -> m, as fitted
    stderr_m: dict = dataclasses.field(default_factory=dict)
    # the held-out costs without and with them, windows improved, both shares (refit ran)
    heldout_cost: dict | None = None
    reason: str = ""

    def to_json(self) -> dict:
        return {
            "tested": self.tested,
            "kept": self.kept,
            "statistic": self.statistic,
            "p_value": self.p_value,
            "alpha": ALPHA,
            "offsets_m": dict(self.offsets_m),
            "stderr_m": dict(self.stderr_m),
            "heldout_cost": None if self.heldout_cost is None else dict(self.heldout_cost),
            "reason": self.reason,
        }

    def line(self) -> str:
        """One line for the progress log."""
        vals = ", ".join(f"{c} {v * 1e3:+.3f} mm" for c, v in self.offsets_m.items())
        return f"sensor offsets: {vals + ': ' if vals else ''}{self.reason}"


def carries(share_fit: float, share_heldout: float) -> bool:
    """Whether offsets that take `share_fit` off the fit runs' cost and `share_heldout` off
    the held-out runs' are the sensors' (kept), not part of a model error."""
    return share_heldout >= max(TRANSFER * share_fit, DOMINANT)


def columns(W) -> np.ndarray:
    """(K, C * n, C) the weighted residual's derivative by each channel's offset, in units
    of the channel's scale (the residual is (model - data) x mask x scale)."""
    K, C, n = W.target.shape
    out = np.zeros((K, C, n, C))
    for ci in range(C):
        out[:, ci, :, ci] = W.mask[:, ci, :]
    return out.reshape(K, C * n, C)


def score_test(final, S) -> tuple[float, float]:
    """(statistic, p-value) of the score test for the offsets' Q coefficients at a fit
    without them: `final` the fit's end (r, A, B), S their columns. The per-window profiled
    scores are centred before they estimate the variance (a common offset moves every
    window's score alike, which an uncentred estimate would count as variance)."""
    r, A, B = final
    K, P, Q = A.shape[0], A.shape[2], S.shape[2]
    blocks = _blocks(r, np.concatenate([A, S], axis=2), B)
    H, _, Binv = _schur(blocks, 0.0)
    _, AtB, _, Atr, Btr = blocks
    g_k = Atr - np.einsum("kpi,kij,kj->kp", AtB, Binv, Btr)
    Huu_inv = psd_pinv(H[:P, :P])[0]
    L = np.concatenate([-H[P:, :P] @ Huu_inv, np.eye(Q)], axis=1)
    e_k = g_k @ L.T  # (K, Q) efficient scores
    G = e_k.sum(0)
    d = e_k - e_k.mean(0)
    M = d.T @ d * K / max(K - 1, 1)
    Minv = psd_pinv(M)[0]
    stat = float(G @ Minv @ G)
    return stat, float(chi2_sf(stat, Q))


POSITIONS = ("frame_m", "head_rel_m")  # the columns of `WindowSet.pos0`


def shifted(W, offsets: dict, *, positions: bool = True):
    """The window set with `offsets` (channel -> m) taken out of its records (and, with
    `positions`, out of the measured start positions the model starts from)."""
    if W is None or not offsets:
        return W
    target, pos0 = W.target.copy(), W.pos0.copy()
    for ci, c in enumerate(W.channels):
        if c in offsets:
            target[:, ci] -= offsets[c] * (W.mask[:, ci] > 0)
    if positions:
        for j, c in enumerate(POSITIONS):
            pos0[:, j] -= offsets.get(c, 0.0)
    return dataclasses.replace(W, target=target, pos0=pos0)


def _moved_start(V, offsets: dict):
    """Nuisance fitted with the start positions as measured, for starts with the offsets
    taken out: the same start, so the offsets move into the start-position offsets."""
    V = np.array(V, dtype=float)
    if V.shape[1] >= 4:
        for j, c in enumerate(POSITIONS):
            V[:, 2 + j] += offsets.get(c, 0.0)
    return V


def heldout_cost(prob, u, W, start_V):
    """((K,) each held-out window's cost at globals u, inf where the model could not be
    simulated; the nuisance refitted to get it)."""
    Wa = window_arrays(W)
    V = fit_nuisance(prob, u, start_V, Wa)
    r, ok = residuals(prob, jnp.asarray(u), jnp.asarray(V), Wa)
    return np.where(np.asarray(ok), 0.5 * np.sum(np.asarray(r) ** 2, axis=1), np.inf), V


def resolve(prob, res, prep, spec, start_nuisance, log):
    """(SensorOffsets, LMResult, Prepared, V_held): the offsets tested at the fit `res` and,
    where they are significant and carry to the held-out runs, kept: the result continued
    with them (its globals and covariances cut back to the problem's P) and both window
    sets corrected. Otherwise `res` and `prep` come back as they were. V_held: the held-out
    windows' nuisance refitted at the returned result (as `fit._run.evaluate` would refit
    it), or None when the held-out runs were not evaluated."""
    if getattr(prob, "free_offsets", False):
        return SensorOffsets(False, reason="not looked for: the windows are compared up to a"
                             " constant each (the records drift)"), res, prep, None
    if res.final is None:
        return SensorOffsets(False, reason="not tested: the Jacobian at the end is not"
                             " finite"), res, prep, None
    W = prep.W_fit
    S = columns(W)
    stat, p = score_test(res.final, S)
    if not p < ALPHA:
        return SensorOffsets(True, statistic=stat, p_value=p,
                             reason=f"none (score test p = {p:.2g})"), res, prep, None
    P, Q = res.state.u.shape[0], S.shape[2]
    state = LMState(u=np.concatenate([res.state.u, np.zeros(Q)]), V=res.state.V.copy(),
                    lam=1e-2, iteration=0, cost=math.nan, history=[])
    r1 = levenberg_marquardt(prob, window_arrays(W), state, max_iterations=spec.max_iterations,
                             tolerance=spec.tolerance, linear=S)
    theta = r1.state.u[P:]
    sd = np.sqrt(np.maximum(np.diag(r1.cov_u)[P:], 0.0))
    offs = {c: float(theta[i] / prep.scale[i]) for i, c in enumerate(W.channels)}
    # a direction the data do not fix has no standard error (JSON null, not NaN)
    ses = {c: float(sd[i] / prep.scale[i]) if np.isfinite(sd[i]) else None
           for i, c in enumerate(W.channels)}
    base = SensorOffsets(True, statistic=stat, p_value=p, offsets_m=offs, stderr_m=ses)
    if prep.W_held is None:
        return dataclasses.replace(base, reason=f"significant (p = {p:.2g}) but not kept:"
                                   " no held-out runs to confirm them"), res, prep, None
    Wh = prep.W_held
    V0 = start_nuisance(Wh, spec.start_offsets)
    c0, V_without = heldout_cost(prob, res.state.u, Wh, V0)
    # without start-position offsets, the model starts from the positions as measured,
    # in the refit and hence here
    pos = V0.shape[1] >= 4
    # from the nuisance just fitted, moved to the same starts: the offsets are small, so a
    # step or two settles it (from V0 it takes the whole refinement again)
    c1, V_with = heldout_cost(prob, r1.state.u[:P], shifted(Wh, offs, positions=pos),
                              _moved_start(V_without, offs) if pos else V_without)
    if not (np.all(np.isfinite(c0)) and np.all(np.isfinite(c1))):
        return dataclasses.replace(
            base, reason=f"significant on the fit runs (p = {p:.2g}) but not kept: the"
            " model could not be simulated in some held-out windows, with or without them"
        ), res, prep, None
    without, with_ = float(np.sum(c0)), float(np.sum(c1))
    better = int(np.sum(c1 < c0))
    held = {"without": without, "with": with_, "windows_better": better,
            "windows": int(c0.size)}
    gain_fit = 1.0 - r1.state.cost / max(res.state.cost, 1e-300)
    gain_held = 1.0 - with_ / max(without, 1e-300)
    held.update(share_fit=gain_fit, share_heldout=gain_held)
    pinned = [short_name(spec.parameters[i]) if i < len(spec.parameters) else f"global {i}"
              for i, b in enumerate(at_bound(prob, r1.state.u[:P])) if b]
    if pinned:  # the model with them taken out still cannot follow the records
        return dataclasses.replace(
            base, heldout_cost=held,
            reason=f"significant on the fit runs (p = {p:.2g}) but not kept: the fit with"
            f" them ends at a bound of {', '.join(pinned)}; the"
            " model misses more than a sensor's offset"), res, prep, V_without
    if not carries(gain_fit, gain_held):
        return dataclasses.replace(
            base, heldout_cost=held,
            reason=f"significant on the fit runs (p = {p:.2g}) but not kept: they take"
            f" {gain_fit:.1%} off the fit runs' cost and {gain_held:.1%} off the held-out"
            f" runs' ({better} of {c0.size} windows lower); a model error more than a"
            " sensor's offset"), res, prep, V_without
    keep = [i for i in r1.covariance.not_identified if i < P]
    cut = dataclasses.replace(
        r1,
        state=dataclasses.replace(r1.state, u=r1.state.u[:P],
                                  V=_moved_start(r1.state.V, offs) if pos else r1.state.V,
                                  iteration=res.n_iterations + r1.n_iterations,
                                  history=res.state.history + r1.state.history),
        cov_u=r1.cov_u[:P, :P],
        cov_u_robust=r1.cov_u_robust[:P, :P],
        n_iterations=res.n_iterations + r1.n_iterations,
        seconds=res.seconds + r1.seconds,
        covariance=dataclasses.replace(r1.covariance, not_identified=keep),
        final=None,
    )
    prep = dataclasses.replace(prep, W_fit=shifted(W, offs, positions=pos),
                               W_held=shifted(Wh, offs, positions=pos))
    kept = dataclasses.replace(
        base, kept=True, heldout_cost=held,
        reason=f"kept (score test p = {p:.2g}; they take {gain_fit:.1%} off the fit runs'"
        f" cost and {gain_held:.1%} off the held-out runs'): the records compared up to them")
    return kept, cut, prep, V_with
