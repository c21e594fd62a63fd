"""The Fisher information of rig runs, from the fit's own windowed residuals.

For white Gaussian sensor noise of standard deviation sigma_c on channel c, the fit's
residual divided by sigma_c has unit variance, and the Fisher information of the fitted
parameters in one window is J^T J of that whitened residual. The fit's problem already
takes a per-channel scale, so a design problem is the fit's problem with scale 1 / sigma_c.
Every window also carries the fit's nuisance (the two unmeasured initial rates); the
information that is left for the parameters once those are estimated too is the Schur
complement A^T A - A^T B (B^T B)^-1 B^T A, which `fit._optimise._schur` computes for the
fit's own steps and covariance. It is used here as it is (at lambda = 0), per run, so the
information of a set of runs is the sum of theirs.

The fit starts every window from the *measured* positions. When it estimates offsets of
them as nuisance too (`fit.start_offsets`, the default), they are profiled out with the
rates: S is then the Schur complement against all four nuisance columns. When it does not,
a start error e_k (covariance D, the two channels' noise) leaves a transient G_k e_k in
window k (G = d residual / d start position), which the white-noise formula ignores and
which, for that fit, dominated the scatter of the fitted values (docs/design.md). Each
window's share of it is additive too, Q = sum_k (A~_k^T G_k) D (G_k^T A~_k) with A~_k = A_k
profiled against that window's rates, and the fit's estimate then scatters with the
sandwich covariance S^-1 (S + Q) S^-1. `Information` carries both S and Q.

The fit drives every window with the *recorded* ram, smoothed first (`fit._ram`): for a
sine run the periodic smoother (a constant, a quadratic trend and the fundamental, at the
frequency it estimates) leaves the error e = Phi c in the span of its columns Phi and of
the frequency's derivative, c ~ N(0, sigma_r^2 (Phi^T Phi)^-1) over the whole record. That
error is common to every window of the run, so its share is per run:
Q_ram = sigma_r^2 X (Phi^T Phi)^-1 X^T, X = sum over the run's windows of A~^T J,
J = d residual / d c (forward mode, the window's ram perturbed along Phi). It adds to Q.
A multi-sine or chirp (smoothed locally, its error local and small) gets none.

The information is reported for log-parameters (relative errors), d log p / du being the
fit's own bounded-log transform; log det is then the D-criterion up to a constant.
"""

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from pantojax import RamLoad, delta3, make_field, simulate_batch, trace

from .._loss import linearize, make_problem, window_arrays, window_residual
from .._optimise import _blocks, _schur, fit_nuisance
from .._ram import _design as ram_columns
from .._run import start_nuisance, window_solver_options
from .._windows import WindowSet
from ._candidates import SENSOR_RANGE_M


@dataclasses.dataclass(frozen=True)
class Point:
    """Where the information is taken: parameter values and the noise that weighs it.

    Attributes:
        values: config key -> value, in the spec's order.
        sigma_m: channel -> sensor noise standard deviation, m.
        source: where the values and the noise came from, in words.
    """

    values: dict
    sigma_m: dict
    source: dict


def design_problem(cfg, spec, point: Point, *, height: float):
    """The fit's problem at `point`, weighted by 1 / sigma per channel; and its u."""
    keys = list(spec.parameters)
    prob = make_problem(
        cfg.model,
        (),
        keys,
        [spec.bounds[k] for k in keys],
        height=height,
        channels=spec.channels,
        scale=[1.0 / point.sigma_m[c] for c in spec.channels],
        options=window_solver_options(spec.window_s),
    )
    u = np.asarray(prob.from_params(jnp.asarray([point.values[k] for k in keys])))
    return prob, u


def profiled_by_group(A, B, group, n_groups: int) -> np.ndarray:
    """Information of the globals with each window's nuisance profiled out, summed per
    group (run): (G, P, P), by the fit's Schur complement (lambda = 0)."""
    r = np.zeros(A.shape[:2])
    out = np.zeros((n_groups, A.shape[2], A.shape[2]))
    for g in range(n_groups):
        sel = np.flatnonzero(group == g)
        if sel.size:
            S, _, _ = _schur(_blocks(r[sel], A[sel], B[sel]), 0.0)
            out[g] = S
    return out


def to_log_params(prob, u, info_u: np.ndarray) -> np.ndarray:
    """Information in u (the fit's bounded-log coordinates) -> in log-parameters."""
    uu = jnp.asarray(u)
    d = np.asarray(prob.dparams_du(uu)) / np.asarray(prob.to_params(uu))
    return info_u / np.multiply.outer(d, d)


@dataclasses.dataclass(frozen=True)
class Information:
    """Per run (R, P, P), log-parameters: S, the white-noise information with the rates
    profiled out (the fit's Schur complement); Q, the share of the noise the white formula
    leaves out (the start positions' when the fit does not estimate their offsets, and the
    smoothed ram's); Q_ram, the ram's part of Q."""

    S: np.ndarray
    Q: np.ndarray
    Q_ram: np.ndarray | None = None


@dataclasses.dataclass(frozen=True)
class RamDirections:
    """Where the smoothed ram's error lies, per window of a window set: Phi (K, n, p) the
    error directions at the window's samples; cinv (R, p, p) per run, (Phi^T Phi)^-1 over
    the whole record (zero for a run without them); sigma_m the ram sensor's noise, m."""

    Phi: np.ndarray
    cinv: np.ndarray
    sigma_m: float


def sine_ram_directions(cand, *, settle_s: float, rate_hz: float) -> np.ndarray | None:
    """The periodic smoother's error directions over a sine candidate's recorded samples
    (n, 6): its columns (constant, Legendre trend, cos and sin of the fundamental) and the
    fitted sine's derivative by its frequency, (t - t0) r'(t) / f; None for a multi-sine or
    a chirp (smoothed locally)."""
    if cand.kind != "sine":
        return None
    f, a = cand.frequencies_hz[0], cand.amplitude_m
    tr = np.arange(int(round(cand.duration_s * rate_hz)) + 1) / rate_hz
    dfreq = 2 * np.pi * tr * a * np.cos(2 * np.pi * f * (settle_s + tr))
    return np.column_stack([ram_columns(tr, f, 1), dfreq])


@eqx.filter_jit
def _ram_jacobians(prob, u, V, Wa, Phi):
    fwd = dataclasses.replace(prob.options, adjoint="forward")

    def one(args):
        v, w, phi = args

        def f(c):
            return window_residual(prob, u, v, {**w, "ram": w["ram"] + phi @ c}, fwd)[0]

        return jax.jacfwd(f)(jnp.zeros(phi.shape[1]))

    return jax.lax.map(one, (V, Wa, Phi))


def ram_noise_share(prob, u, V4, W: WindowSet, A, B, ram: RamDirections) -> np.ndarray:
    """Q_ram per run (R, P, P), in u: sigma_r^2 X cinv X^T, X = sum over the run's windows
    of A~^T J (A~ = A profiled against the window's nuisance B, J = d residual / d c)."""
    R = len(W.run_ids)
    out = np.zeros((R, A.shape[2], A.shape[2]))
    sel = np.flatnonzero(np.any(ram.Phi != 0, axis=(1, 2)))
    if not sel.size or not ram.sigma_m > 0:
        return out
    Wa = {k: v[sel] for k, v in window_arrays(W).items()}
    J = np.asarray(
        _ram_jacobians(prob, jnp.asarray(u), jnp.asarray(V4[sel]), Wa, jnp.asarray(ram.Phi[sel]))
    )
    As, Bs = A[sel], B[sel]
    AtJ = np.einsum("kmp,kmj->kpj", As, J)
    AtB = np.einsum("kmp,kmq->kpq", As, Bs)
    BtJ = np.einsum("kmp,kmj->kpj", Bs, J)
    BtB = np.einsum("kmp,kmq->kpq", Bs, Bs)
    X = AtJ - np.einsum("kpq,kqj->kpj", AtB, np.linalg.solve(BtB, BtJ))
    Xr = np.zeros((R, A.shape[2], J.shape[2]))
    np.add.at(Xr, W.run[sel], X)
    return ram.sigma_m**2 * np.einsum("rpi,rij,rqj->rpq", Xr, ram.cinv, Xr)


def start_noise_share(A, B, G, D, group, n_groups: int) -> np.ndarray:
    """sum over each group's windows of (A~^T G) D (G^T A~), A~ = A profiled against B."""
    AtG = np.einsum("kmp,kmj->kpj", A, G)
    AtB = np.einsum("kmp,kmq->kpq", A, B)
    BtG = np.einsum("kmp,kmj->kpj", B, G)
    BtB = np.einsum("kmp,kmq->kpq", B, B)
    X = AtG - np.einsum("kpq,kqj->kpj", AtB, np.linalg.solve(BtB, BtG))
    per_window = np.einsum("kpi,ij,kqj->kpq", X, D, X)
    out = np.zeros((n_groups, A.shape[2], A.shape[2]))
    np.add.at(out, group, per_window)
    return out


def run_information(
    prob, u, V, W: WindowSet, start_sigma_m, *, offsets=False, ram: RamDirections | None = None
) -> Information:
    """Information per run of a window set (see `Information`); `start_sigma_m`: noise of
    the two measured start positions (frame_m, head_rel_m), m; `offsets`: the fit estimates
    the start-position offsets (profiled out, no start-noise share); `ram`: the smoothed
    ram's error directions (None: no ram share). Raises RuntimeError if a window cannot be
    simulated."""
    V = np.asarray(V)
    # the start offsets where V carries them (the fit's own, fitted), else zero
    V4 = V if V.shape[1] == 4 else np.concatenate([V[:, :2], np.zeros((len(V), 2))], axis=1)
    _, A, B4, ok = linearize(prob, jnp.asarray(u), jnp.asarray(V4), window_arrays(W))
    if not np.all(ok):
        bad = [W.run_ids[W.run[k]] for k in np.flatnonzero(~np.asarray(ok))]
        raise RuntimeError(f"windows of {sorted(set(bad))} could not be simulated")
    A, B4 = np.asarray(A), np.asarray(B4)
    B, G = B4[..., :2], B4[..., 2:]
    R = len(W.run_ids)
    if offsets:
        S = profiled_by_group(A, B4, W.run, R)
        Q = np.zeros_like(S)
    else:
        S = profiled_by_group(A, B, W.run, R)
        Q = start_noise_share(A, B, G, np.diag(np.square(start_sigma_m)), W.run, R)
    Qr = (
        np.zeros_like(S)
        if ram is None
        else ram_noise_share(prob, u, V4, W, A, B4 if offsets else B, ram)
    )
    return Information(
        to_log_params(prob, u, S), to_log_params(prob, u, Q + Qr), to_log_params(prob, u, Qr)
    )


def in_hand_information(prob, u, W: WindowSet, start_sigma_m, *, offsets=False) -> Information:
    """Per-run information of the data in hand, in the fit's windows: the nuisance is
    refined at the parameters as the fit leaves them (`fit_nuisance`)."""
    V0 = start_nuisance(W, offsets)
    V = fit_nuisance(prob, jnp.asarray(u), V0, window_arrays(W))
    if offsets:
        return run_information(prob, u, V, W, start_sigma_m, offsets=True)
    return run_information(prob, u, V, W, start_sigma_m)


def scatter(S: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """The fit's covariance S^-1 (S + Q) S^-1 (log-parameters)."""
    Si = np.linalg.pinv(S)
    return Si @ (S + Q) @ Si


@dataclasses.dataclass(frozen=True)
class Simulated:
    """Candidate runs simulated from rest at the parameters, windowed as the fit would cut
    them.

    W: windows of every simulated candidate (target = the model itself, so r = 0).
    V: the windows' true initial rates.
    kept: indices (into the candidate list) of the runs in W, in W.run order.
    dropped: index -> why (not simulable, outside a sensor's range).
    peak_m: index -> channel -> peak |displacement| over the record.
    ram_Phi, ram_cinv: the smoothed ram's error directions per window and (Phi^T Phi)^-1
    per run (`RamDirections` without the noise; zero for a multi-sine or chirp).
    """

    W: WindowSet
    V: np.ndarray
    kept: tuple
    dropped: dict
    peak_m: dict
    ram_Phi: np.ndarray | None = None
    ram_cinv: np.ndarray | None = None

    def ram(self, sigma_m: float) -> RamDirections:
        return RamDirections(self.ram_Phi, self.ram_cinv, float(sigma_m))


def window_starts(spec, duration_s: float) -> np.ndarray:
    """Where `fit._windows.cut_windows` starts the fit's windows in a run of `duration_s`."""
    t_end = duration_s - spec.window_s
    if spec.windows_per_run == 1:
        return np.asarray([spec.skip_s])
    return np.linspace(spec.skip_s, t_end, spec.windows_per_run)


def _simulate(prob, u, cands, *, rate_hz, settle_s):
    model, effects = prob.build(jnp.asarray(u))
    span = settle_s + max(c.duration_s for c in cands)
    ts = np.arange(int(round(span * rate_hz)) + 1) / rate_hz
    rams = jnp.asarray(np.stack([c.ram(ts, settle_s) for c in cands]))

    def build(ram):
        return make_field(model, RamLoad(trace(jnp.asarray(ts), ram)), prob.height, effects)

    fields = eqx.filter_vmap(build)(rams)
    opts = dataclasses.replace(prob.options, max_steps=int(20000 * span))
    sim = simulate_batch(fields, ts=ts, options=opts, throw=False)
    return ts, sim, model


def simulate_candidates(prob, u, cands, spec, *, rate_hz: float, settle_s: float) -> Simulated:
    """Simulate every candidate from rest for `settle_s` (the rig's run-up, not recorded)
    plus its duration, and cut the fit's windows from the record."""
    ts, sim, model = _simulate(prob, u, cands, rate_hz=rate_hz, settle_s=settle_s)
    ok = sim.ok()
    n = int(round(spec.window_s * rate_hz)) + 1
    ch = {k: np.asarray(sim.channels[k]) for k in ("ram_m", "frame_m", "head_rel_m")}
    x = np.asarray(sim.ys["x"])
    d3 = np.asarray(jax.vmap(jax.vmap(lambda th: delta3(model.frame, th)))(jnp.asarray(x[..., 0])))
    out = {k: [] for k in ("t", "ram", "target", "pos0", "rate0", "run", "phi")}
    cinv = []
    kept, dropped, peak = [], {}, {}
    for i, c in enumerate(cands):
        rec = (ts >= settle_s - 1e-9) & (ts <= settle_s + c.duration_s + 1e-9)
        peak[i] = {k: float(np.max(np.abs(ch[k][i][rec]))) for k in ch} if ok[i] else {}
        if not ok[i]:
            dropped[i] = "the model could not be simulated"
            continue
        over = [k for k, lim in SENSOR_RANGE_M.items() if peak[i][k] > lim]
        if over:
            dropped[i] = f"{over[0]} peaks at {peak[i][over[0]] * 1e3:.1f} mm, beyond its sensor"
            continue
        phi = sine_ram_directions(c, settle_s=settle_s, rate_hz=rate_hz)
        cinv.append(np.zeros((6, 6)) if phi is None else np.linalg.inv(phi.T @ phi))
        for s in window_starts(spec, c.duration_s):
            j = int(round((settle_s + s) * rate_hz))
            sl = slice(j, j + n)
            jr = int(round(s * rate_hz))
            out["phi"].append(np.zeros((n, 6)) if phi is None else phi[jr : jr + n])
            rate_f = x[i, j, 1] * d3[i, j]
            out["t"].append(ts[sl])
            out["ram"].append(ch["ram_m"][i][sl])
            out["target"].append([ch[k][i][sl] for k in spec.channels])
            out["pos0"].append([ch["frame_m"][i][j], ch["head_rel_m"][i][j]])
            out["rate0"].append([rate_f, x[i, j, 3] - rate_f])
            out["run"].append(len(kept))
        kept.append(i)
    target = np.asarray(out["target"])
    W = WindowSet(
        t=np.asarray(out["t"]),
        ram=np.asarray(out["ram"]),
        target=target,
        mask=np.ones_like(target),
        pos0=np.asarray(out["pos0"]),
        rate0=np.asarray(out["rate0"]),
        run=np.asarray(out["run"]),
        run_ids=tuple(str(i) for i in kept),
        channels=tuple(spec.channels),
    )
    return Simulated(
        W, W.rate0.copy(), tuple(kept), dropped, peak, np.asarray(out["phi"]), np.asarray(cinv)
    )
