"""Sim-to-real gap diagnosis: where the fitted model misses the data, which catalogued effect
explains it, and how far the gap shrinks when that effect is added.

Stages (docs/diagnose.md gives the reasoning and every threshold):

1. Baseline: the configured fit (`fit._run.run_lm`), or a `fitted.json` read back.
2. Where: every run's windows (fitted and held-out; per-window nuisance: start rates and
   offsets of the measured start positions) broken down by run, channel, harmonic of the
   run's excitation (f/2, f, 3f/2, 2f, 3f, 4f) and phase of the cycle (head on its stops,
   broken away, model and data disagreeing about contact), against a noise model (white
   sensor noise plus the ram sensor's noise pushed through the fitted model); the residual
   whitened by it, with the fitted parameters and the nuisance projected out, is tested for
   whiteness (Ljung-Box) and for correlation with the ram.
3. Which: every catalogue column (`fit._effects`) is scored at the fitted baseline by a
   score (Lagrange-multiplier) test; no refit. The leading significant candidates are then
   refitted with the baseline parameters on training runs and judged on held-out runs.
4. How far: the held-out gap before and after, by band and channel.
"""

from __future__ import annotations

import dataclasses
import json
import math
import statistics
import time
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from pantojax import InputError
from pantojax._config import model_leaf

from . import _effects, _noise, _recorder
from ._loss import (
    _chunked,
    _map,
    _resolve,
    make_problem,
    residuals,
    window_arrays,
    window_channels,
    window_residual,
)
from ._optimise import COND_MAX, FitFailed, LMState, fit_nuisance
from ._ram import noise_sigma, peak_frequency
from ._run import (
    band_gaps,
    evaluate,
    prepare,
    run_lm,
    short_name,
    start_nuisance,
    total_gap,
    window_solver_options,
)
from ._spec import FitSpec
from ._stats import chi2_sf
from ._windows import WindowSet, cut_windows

# --------------------------------------------------------------------------------------------
# Thresholds (each documented in docs/diagnose.md; all may be set in the config's
# `diagnose:` section)

DEFAULTS = {
    # family-wise level of the score tests, Bonferroni over every tested column
    "alpha": 0.01,
    # family-wise level of the noise tests (whiteness, ram cross-correlation), Bonferroni
    # over run-channels (and lags)
    "alpha_noise": 0.01,
    # Ljung-Box lags per window
    "ljung_box_lags": 10,
    # candidates refitted at each step, best scores first (only significant ones, and not
    # one whose column is that of a better one)
    "top_k": 4,
    # a candidate "accounts for the gap" when it removes at least this share of the excess
    # held-out residual power (residual power above the noise floor): effects that are
    # there remove nearly all of it (0.93-1.0 in the benchmark), surrogates for an effect
    # outside the catalogue up to ~0.86
    "explained_fraction": 0.9,
    # the held-out residual power must exceed the noise model's by at least this share of
    # itself for a gap to count as confirmed there (the noise power is estimated to ~10 %)
    "min_excess_fraction": 0.25,
    # LM iterations of each refit
    "refit_iterations": 15,
    # unscored lead of every diagnosis window, s (0: the config's windows as they are)
    "burn_in_s": 0.0,
    # share of each window (from its start) left out of the score test, where a candidate
    # mode's deflection, started at zero, has not yet settled
    "score_skip_fraction": 0.4,
    # mode grid spacing (ratio of neighbouring frequencies)
    "grid_ratio": 1.2,
    # difference order of the noise estimator
    "noise_difference_order": 3,
    # Monte Carlo realisations of the ram sensor's noise pushed through the fitted model
    "noise_realisations": 3,
    # held-out runs for the refit comparison, Hz (None: every second held-out run)
    "test_hz": None,
    # sequential selection: at most this many effects are added, one after another
    "max_effects": 4,
    # an added effect must lower the held-out residual power by at least this share of the
    # noise model's power on the held-out windows (the noise power is estimated to ~10 %:
    # a smaller drop cannot be told from an error of the noise floor)
    "step_margin": 0.1,
    # and it must remove at least this share of the baseline's excess held-out power: on
    # independent data (benchmarks/rigsim) a planted 3 kg link mode was followed by a head
    # mode removing 0.3 % and a ram delay removing 0.03 % of the excess, both spurious, while
    # the shipped benches' second effects (true stops) remove 1.9 % and 11 %
    "min_effect_share": 0.01,
    # the sensor noise's spectrum: "white" (difference-based variance per channel) or
    # "estimated" (a coloured spectrum from the residual, `fit._noise.sensor_acov`). White
    # by default: on the independent benchmark the estimated spectrum took model error on
    # the held-out runs for sensor noise and hid planted effects (benchmarks/README_diagnose.md)
    "noise_spectrum": "auto",
}
_CHOICES = {"noise_spectrum": ("auto", "white", "estimated")}
_RECORDER_LAGS = 30  # Parzen lag window of the recorder-coloured autocovariance
_INT_KEYS = (
    "ljung_box_lags",
    "top_k",
    "max_effects",
    "refit_iterations",
    "noise_difference_order",
    "noise_realisations",
)


def parse_options(cfg) -> dict:
    """The config's `diagnose:` section checked against DEFAULTS."""
    raw = cfg.sections.get("diagnose") or {}
    where = cfg.path
    if not isinstance(raw, dict):
        raise InputError(f"diagnose must be a mapping, got {raw!r}", where=where)
    out = dict(DEFAULTS)
    for k, v in raw.items():
        if k not in DEFAULTS:
            raise InputError(
                f"unknown key diagnose.{k} (expected one of: {', '.join(DEFAULTS)})", where=where
            )
        if k == "test_hz":
            if v is not None and (
                not isinstance(v, list) or not all(isinstance(x, int | float) for x in v)
            ):
                raise InputError(f"diagnose.test_hz must be a list of Hz, got {v!r}", where=where)
            out[k] = None if v is None else [float(x) for x in v]
            continue
        if k in _CHOICES:
            if v not in _CHOICES[k]:
                raise InputError(
                    f"diagnose.{k} must be one of {', '.join(_CHOICES[k])}, got {v!r}", where=where
                )
            out[k] = v
            continue
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise InputError(f"diagnose.{k} must be a number, got {v!r}", where=where)
        if k in _INT_KEYS and (int(v) != v or v < 1):
            raise InputError(f"diagnose.{k} must be a whole number >= 1, got {v!r}", where=where)
        if k in (
            "alpha",
            "alpha_noise",
            "explained_fraction",
            "min_excess_fraction",
            "min_effect_share",
            "score_skip_fraction",
        ) and not (0 <= v < 1 if k == "score_skip_fraction" else 0 < v < 1):
            raise InputError(f"diagnose.{k} must lie in (0, 1), got {v!r}", where=where)
        if k == "burn_in_s" and not v >= 0:
            raise InputError(f"diagnose.burn_in_s must be >= 0, got {v!r}", where=where)
        if k == "step_margin" and not v >= 0:
            raise InputError(f"diagnose.step_margin must be >= 0, got {v!r}", where=where)
        if k == "grid_ratio" and not v > 1.01:
            raise InputError(f"diagnose.grid_ratio must exceed 1.01, got {v!r}", where=where)
        out[k] = int(v) if k in _INT_KEYS else float(v)
    return out


# --------------------------------------------------------------------------------------------
# Small statistics (no scipy at run time)


def chi2_1_isf(p: float) -> float:
    """The chi2_1 value exceeded with probability p."""
    z = statistics.NormalDist().inv_cdf(1.0 - p / 2.0)
    return z * z


def ljung_box(x: np.ndarray, lags: int) -> float:
    """Ljung-Box Q of one series for lags 1..lags."""
    x = np.asarray(x, dtype=float)
    x = x - x.mean()
    n = x.size
    den = float(np.dot(x, x))
    if den <= 0 or n <= lags + 2:
        return 0.0
    q = 0.0
    for k in range(1, lags + 1):
        rho = float(np.dot(x[k:], x[:-k])) / den
        q += rho * rho / (n - k)
    return n * (n + 2) * q


def estimate_frequency(run) -> float:
    """The run's excitation frequency, Hz: the manifest's actual_frequency_hz when given,
    else the ram spectrum's peak near the nominal frequency (parabolic interpolation)."""
    if run.actual_frequency_hz is not None:
        return float(run.actual_frequency_hz)
    t, r = run.t_s, run.channel("ram_m")
    ok = np.isfinite(r)
    rate = run.sample_rate_hz
    grid = t[0] + np.arange(int((t[-1] - t[0]) * rate)) / rate
    return peak_frequency(grid, np.interp(grid, t[ok], r[ok]), run.frequency_hz)


# --------------------------------------------------------------------------------------------
# Windows


def concat_windows(*sets) -> WindowSet:
    """Window sets of distinct runs stacked into one (same grid and channels)."""
    sets = [s for s in sets if s is not None]
    run_ids, runs = [], []
    for s in sets:
        runs.append(s.run + len(run_ids))
        run_ids += list(s.run_ids)
    return WindowSet(
        t=np.concatenate([s.t for s in sets]),
        ram=np.concatenate([s.ram for s in sets]),
        target=np.concatenate([s.target for s in sets]),
        mask=np.concatenate([s.mask for s in sets]),
        pos0=np.concatenate([s.pos0 for s in sets]),
        rate0=np.concatenate([s.rate0 for s in sets]),
        run=np.concatenate(runs),
        run_ids=tuple(run_ids),
        channels=sets[0].channels,
        ram_fits=tuple(f for s in sets for f in s.ram_fits),
        ram_rate=(
            np.concatenate([s.ram_rate for s in sets])
            if all(s.ram_rate is not None for s in sets)
            else None
        ),
    )


def _skip_start(W: WindowSet, fraction: float) -> WindowSet:
    """The window set with the first `fraction` of every window masked out."""
    nb = int(round(fraction * (W.t.shape[1] - 1)))
    if nb == 0:
        return W
    mask = W.mask.copy()
    mask[:, :, :nb] = 0.0
    return dataclasses.replace(W, mask=mask, target=W.target * mask)


def _cut(spec: FitSpec, ds, ids, rate_hz, burn_in_s: float = 0.0) -> WindowSet | None:
    """Windows of `spec`'s length plus a leading burn-in whose samples are masked out."""
    if not ids:
        return None
    W = cut_windows(
        ds,
        list(ids),
        channels=spec.channels,
        length_s=spec.window_s + burn_in_s,
        per_run=spec.windows_per_run,
        skip_s=spec.skip_s,
        rate_hz=rate_hz,
        ram_smoothing=spec.ram_smoothing,
    )
    nb = int(round(burn_in_s * rate_hz))
    if nb == 0:
        return W
    mask = W.mask.copy()
    mask[:, :, :nb] = 0.0
    return dataclasses.replace(W, mask=mask, target=W.target * mask)


# --------------------------------------------------------------------------------------------
# The score pass: residual Jacobians w.r.t. globals, nuisance rates, initial positions and
# the candidates' amplitude leaves (linear, at their off values), by forward mode


def _set_leaves(base, setters, theta):
    i = 0
    for key, shape, off in setters:
        n = int(np.prod(shape)) if shape else 1
        val = jnp.asarray(off) + jnp.reshape(theta[i : i + n], shape)
        base = eqx.tree_at(_resolve(key), base, val)
        i += n
    return base


@eqx.filter_jit
def _score_lin(prob, u, theta, setters, V, W):
    fwd = dataclasses.replace(prob.options, adjoint="forward")

    def one(v, w):
        def f(uu, vv, th):
            p2 = eqx.tree_at(lambda p: p.base, prob, _set_leaves(prob.base, setters, th))
            return window_residual(p2, uu, vv, w, fwd)[0]

        p2 = eqx.tree_at(lambda p: p.base, prob, _set_leaves(prob.base, setters, theta))
        r, ok = window_residual(p2, u, v, w, fwd)
        A, B, E = jax.jacfwd(f, argnums=(0, 1, 2))(u, v, theta)
        return r, A, B, E, ok

    return _map(one, V, W)


def score_jacobians(prob, u, V, W: WindowSet, setters):
    """r (K, m), A = dr/du (K, m, P), B = dr/dV (K, m, N: rates, start-position offsets),
    E = dr/dtheta (K, m, J: every candidate column at its off value), ok (K,)."""
    n_theta = sum(int(np.prod(s)) if s else 1 for _, s, _ in setters)
    theta = jnp.zeros((n_theta,))
    setters = tuple((k, tuple(s), float(o)) for k, s, o in setters)

    def fn(p, uu, Vc, Wc):
        return _score_lin(p, uu, theta, setters, Vc, Wc)

    return _chunked(fn, prob, u, V, window_arrays(W))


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


# --------------------------------------------------------------------------------------------
# The noise model: white sensor noise on each response channel plus the ram sensor's noise
# propagated through the fitted model (the model is driven by the *measured* ram, so its
# noise reaches the residual, filtered by the rig's dynamics: colored, not white)


@dataclasses.dataclass
class NoiseModel:
    """Per run (index) and channel (index), in the residual's scaled units.

    sigma_out: sensor noise sd (difference-based estimate on the residual).
    gamma_ram: autocovariance (lags 0 .. n-1) of the ram noise's response, by Monte Carlo.
    sigma_ram_m: the ram sensor's noise, m (per run).
    acov_out: autocovariance (lags 0 .. n-1) of the sensor noise (`fit._noise.sensor_acov`:
        coloured by a recorder's filter, or sigma_out^2 at lag 0 only when white); None:
        white.
    """

    sigma_out: np.ndarray  # (R, C)
    gamma_ram: np.ndarray  # (R, C, n)
    sigma_ram_m: np.ndarray  # (R,)
    acov_out: np.ndarray | None = None  # (R, C, n)

    def sensor_acov(self, ri, ci, n) -> np.ndarray:
        if self.acov_out is not None:
            return self.acov_out[ri, ci, :n]
        g = np.zeros(n)
        g[0] = max(self.sigma_out[ri, ci], 1e-12) ** 2
        return g

    def variance(self) -> np.ndarray:
        if self.acov_out is not None:
            return self.acov_out[..., 0] + self.gamma_ram[..., 0]
        return self.sigma_out**2 + self.gamma_ram[..., 0]


def _ram_noise(W: WindowSet, freqs, rate, order):
    """The ram sensor's noise, m (one value, repeated per run; a sensor's noise is the same
    in every run). With the ram smoothed (`W.ram_fits`), the median of each run's estimate
    (`fit._ram`); else the difference-based estimate on what is left after a least-squares
    fit of each window's harmonics of f / 2 (below 0.4 x rate), median over all windows."""
    fits = [f for f in W.ram_fits if f.method != "none"]
    if fits:
        return np.full(len(W.run_ids), float(np.median([f.sigma_m for f in fits])))
    est = []
    for ri, rid in enumerate(W.run_ids):
        f = freqs[rid]
        for k in np.flatnonzero(W.run == ri):
            t = W.t[k] - W.t[k][0]
            cols = [np.ones_like(t)]
            j = 1
            while j * f / 2 < 0.4 * rate and len(cols) < t.size // 3:
                w = 2 * np.pi * j * f / 2 * t
                cols += [np.cos(w), np.sin(w)]
                j += 1
            X = np.stack(cols, axis=1)
            coef, *_ = np.linalg.lstsq(X, W.ram[k], rcond=None)
            est.append(noise_sigma(W.ram[k] - X @ coef, order))
    return np.full(len(W.run_ids), float(np.median(est)) if est else 0.0)


def _ram_noise_draw(W: WindowSet, s_ram, rng):
    """One draw of the noise the model's ram carries, on the window grid (K, n): white
    noise of the ram sensor's sigma, put through each run's ram smoother (`fit._ram`) on
    the run's own samples when the ram is smoothed."""
    out = np.zeros_like(W.ram)
    for ri in range(len(W.run_ids)):
        sel = np.flatnonzero(W.run == ri)
        rf = W.ram_fits[ri] if W.ram_fits else None
        if rf is None or rf.method == "none":
            out[sel] = rng.normal(size=(sel.size, W.ram.shape[1])) * s_ram[ri]
            continue
        e = rf.apply(rng.normal(size=rf.t.size) * s_ram[ri])
        for k in sel:
            out[k] = np.interp(W.t[k], rf.t, e)
    return out


def noise_model(prob, u, V, W: WindowSet, freqs, rate, opts, model_ch=None, *,
                recorder=None) -> NoiseModel:
    """Estimate the noise model on a window set at a fitted model (see `NoiseModel`).

    `recorder`: the recorder filter seen in the ram's noise (`fit._recorder.detect`); with
    `noise_spectrum: auto` and a filter detected, the sensor noise is coloured by it and the
    ram sensor's sigma is its passband level."""
    Wa = window_arrays(W)
    if model_ch is None:
        model_ch, _ = window_channels(prob, jnp.asarray(u), jnp.asarray(V), Wa)
        model_ch = {k: np.asarray(v) for k, v in model_ch.items()}
    scale = np.asarray(prob.scale)
    order = opts["noise_difference_order"]
    R, C, n = len(W.run_ids), len(W.channels), W.t.shape[1]
    # a sensor's noise is the sensor's, the same in every run: pooled over all windows
    sigma_out = np.zeros((R, C))
    for ci, c in enumerate(W.channels):
        est = []
        for k in range(W.t.shape[0]):
            m = W.mask[k, ci] > 0
            if m.sum() > order + 2:
                est.append(noise_sigma((model_ch[c][k][m] - W.target[k, ci][m]) * scale[ci], order))
        sigma_out[:, ci] = float(np.median(est)) if est else 0.0
    s_ram = _ram_noise(W, freqs, rate, order)
    filtered = (opts["noise_spectrum"] == "auto" and recorder is not None
                and recorder.detected)
    if filtered:
        # the ram's noise where the rig responds, not the filter's tail
        s_ram = np.full_like(s_ram, recorder.passband_sigma_m)
    gamma = np.zeros((R, C, n))
    counts = np.zeros((R, C))
    d_ram = np.zeros((R, C))  # what the difference estimator sees of the ram noise's response
    rng = np.random.default_rng(opts.get("seed", 0))
    if np.any(s_ram > 0):
        for _ in range(int(opts["noise_realisations"])):
            e = _ram_noise_draw(W, s_ram, rng)
            Wp = dict(Wa, ram=jnp.asarray(W.ram + e))
            if "ram_rate" in Wa:
                Wp["ram_rate"] = jnp.asarray(W.ram_rate + np.gradient(e, W.t[0], axis=1))
            ch, _ = window_channels(prob, jnp.asarray(u), jnp.asarray(V), Wp)
            for ci, c in enumerate(W.channels):
                p = (np.asarray(ch[c]) - model_ch[c]) * scale[ci] * W.mask[:, ci]
                for k in range(W.t.shape[0]):
                    m = W.mask[k, ci] > 0
                    x = p[k][m]
                    if x.size < 2:
                        continue
                    ac = np.correlate(x, x, mode="full")[x.size - 1 :] / x.size
                    gamma[W.run[k], ci, : ac.size] += ac
                    d_ram[W.run[k], ci] += noise_sigma(x, order) ** 2
                    counts[W.run[k], ci] += 1
    gamma = gamma / np.maximum(counts, 1)[..., None]
    d_ram = d_ram / np.maximum(counts, 1)
    # the residual's difference-based variance counts the ram noise's response too
    sigma_out = np.sqrt(np.maximum(sigma_out**2 - d_ram, 0.1 * sigma_out**2))
    acov = None
    if opts["noise_spectrum"] == "estimated":
        acov = _sensor_spectra(W, model_ch, scale, sigma_out, gamma)
    elif filtered:
        acov = _recorder_spectra(W, model_ch, scale, sigma_out, recorder)
    if acov is not None:
        sigma_out = np.sqrt(acov[..., 0])
    return NoiseModel(sigma_out, gamma, s_ram, acov)


def _sensor_spectra(W: WindowSet, model_ch, scale, sigma_out, gamma):
    """Per channel, the sensor noise's autocovariance from the residual's robust spectrum
    (`fit._noise.sensor_acov`; the same sensor in every run), or None when every channel's
    noise is white; the ram noise's response is taken off it."""
    R, C, n = len(W.run_ids), len(W.channels), W.t.shape[1]
    out = np.zeros((R, C, n))
    out[..., 0] = sigma_out**2
    coloured = False
    for ci, c in enumerate(W.channels):
        full = [k for k in range(W.n_windows) if np.all(W.mask[k, ci] > 0)]
        series = [(model_ch[c][k] - W.target[k, ci]) * scale[ci] for k in full]
        g = _noise.sensor_acov(series, n)
        if g is None:
            continue
        coloured = True
        # what the ram noise's response adds to the residual's spectrum is taken off
        frac = max(1.0 - float(np.mean(gamma[:, ci, 0])) / g[0], 0.1)
        out[:, ci] = g * frac
    return out if coloured else None


def _recorder_spectra(W: WindowSet, model_ch, scale, sigma_out, recorder):
    """Per channel, the sensor noise's autocovariance coloured by the recorder's filter
    (`fit._recorder.channel_spectrum`, from the residual's complete windows of every run);
    a channel with too few windows keeps its white, difference-based sigma."""
    R, C, n = len(W.run_ids), len(W.channels), W.t.shape[1]
    out = np.zeros((R, C, n))
    out[..., 0] = sigma_out**2
    for ci, c in enumerate(W.channels):
        full = [k for k in range(W.n_windows) if np.all(W.mask[k, ci] > 0)]
        S = _recorder.channel_spectrum(
            [(model_ch[c][k] - W.target[k, ci]) * scale[ci] for k in full], recorder
        )
        if S is not None:
            out[:, ci] = _noise.acov_from_spectrum(S, n, max_lag=_RECORDER_LAGS)
    return out


def _whiteners(W: WindowSet, noise: NoiseModel):
    """Per window and channel: the scored sample indices and the Cholesky factor of their
    noise covariance (Toeplitz of the ram-noise response plus the sensor noise)."""
    out = {}
    n = W.t.shape[1]
    lags = np.abs(np.subtract.outer(np.arange(n), np.arange(n)))
    for k in range(W.t.shape[0]):
        ri = W.run[k]
        for ci in range(len(W.channels)):
            idx = np.flatnonzero(W.mask[k, ci] > 0)
            if idx.size == 0:
                out[k, ci] = (idx, None)
                continue
            g = noise.gamma_ram[ri, ci] + noise.sensor_acov(ri, ci, n)
            S = g[lags[np.ix_(idx, idx)]]
            try:
                L = np.linalg.cholesky(S)
            except np.linalg.LinAlgError:
                L = np.linalg.cholesky(S + 1e-9 * np.trace(S) / idx.size * np.eye(idx.size))
            out[k, ci] = (idx, L)
    return out


def whiten(W: WindowSet, noise: NoiseModel, *arrays):
    """Apply the noise model's whitening to residual-shaped arrays (K, C*n, ...)."""
    K, C, n = W.t.shape[0], len(W.channels), W.t.shape[1]
    wh = _whiteners(W, noise)
    outs = []
    for a in arrays:
        a = np.asarray(a)
        b = np.zeros_like(a)
        for (k, ci), (idx, L) in wh.items():
            if L is None:
                continue
            rows = ci * n + idx
            b[k, ci * n : ci * n + idx.size] = np.linalg.solve(L, a[k, rows])
        outs.append(b)
    del K, C
    return outs


# --------------------------------------------------------------------------------------------
# Baseline


@dataclasses.dataclass
class Baseline:
    prob: object
    u: np.ndarray
    values: dict  # key -> fitted value
    source: str
    iterations: int
    seconds: float
    # why the baseline may not represent the data: parameters that ended at their bounds,
    # an ill-conditioned or failed fit (the diagnosis goes on from where it got)
    at_bounds: tuple = ()
    ill_conditioned: bool = False
    note: str | None = None


def _problem(model, effects, keys, bounds, prep, options):
    return make_problem(
        model,
        effects,
        list(keys),
        list(bounds),
        height=prep.height,
        channels=prep.spec.channels,
        scale=prep.scale,
        options=options,
    )


def fitted_values(path: str, spec: FitSpec) -> dict:
    """Fitted parameter values (config key -> value) from a `fitted.json`."""
    p = Path(path)
    try:
        doc = json.loads(p.read_text())
    except OSError as e:
        raise InputError(f"cannot read fitted results: {e.strerror}", where=path) from None
    except json.JSONDecodeError as e:
        raise InputError(f"not valid JSON (line {e.lineno}: {e.msg})", where=path) from None
    params = doc.get("parameters") if isinstance(doc, dict) else None
    if not isinstance(params, dict):
        raise InputError("no 'parameters' mapping (expected a fitted.json)", where=path)
    by_key = {}
    for name, entry in params.items():
        if isinstance(entry, dict) and "value" in entry:
            by_key[entry.get("key", name)] = entry["value"]
    out = {}
    for key in spec.parameters:
        v = by_key.get(key, by_key.get(short_name(key)))
        if v is None:
            raise InputError(
                f"parameters has no value for {key} (the config fits {list(spec.parameters)})",
                where=path,
            )
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise InputError(
                f"parameters.{key}.value must be a finite number, got {v!r}", where=path
            )
        lo, hi = spec.bounds[key]
        if not lo <= v <= hi:  # a fit may end at a bound (fitted.json says at_bound)
            raise InputError(
                f"parameters.{key}.value = {v} lies outside the config's bounds [{lo}, {hi}]",
                where=path,
            )
        out[key] = float(v)
    return out


def baseline_fit(cfg, prep, W_fit, options, *, fitted=None, log=print) -> Baseline:
    """The configured parameters fitted on the configured fit runs (in the diagnosis's
    windows), or read from a `fitted.json`."""
    spec = prep.spec
    keys = spec.parameters
    prob = _problem(cfg.model, (), keys, [spec.bounds[k] for k in keys], prep, options)
    if fitted is not None:
        vals = fitted_values(fitted, spec)
        u = np.asarray(prob.from_params(jnp.asarray([vals[k] for k in keys])))
        return Baseline(prob, u, vals, f"read from {fitted}", 0, 0.0)
    log(f"baseline fit: {', '.join(short_name(k) for k in keys)} on {len(prep.fit_ids)} runs ...")
    start = np.asarray([spec.start[k] for k in keys])
    u0 = np.asarray(prob.from_params(jnp.asarray(start)))
    V0 = start_nuisance(W_fit, spec.start_offsets)
    state = LMState(u=u0, V=V0, lam=1e-2, iteration=0, cost=math.nan, history=[])
    t0 = time.perf_counter()
    note = None
    try:
        res = run_lm(prob, start, W_fit, spec, state=state)
        u, iterations, reason = res.state.u, res.n_iterations, res.reason
        cv = res.covariance  # how far the normal matrix of the globals can be inverted
        ill = not cv.ok or bool(cv.not_identified) or not cv.condition <= COND_MAX
        note = cv.reason or None
    except FitFailed as e:
        if state.iteration == 0:
            raise InputError(f"{e}; check the starting values and bounds", where=cfg.path) from None
        # a lumped model that cannot represent the data can fail late in the fit: go on from
        # its last accepted point and say so
        u, iterations, reason, ill = state.u, state.iteration, f"stopped: {e}", True
        note = str(e)
    except np.linalg.LinAlgError as e:
        u, iterations, reason, ill = state.u, state.iteration, f"stopped: {e}", True
        note = f"singular normal matrix ({e})"
    p = np.asarray(prob.to_params(jnp.asarray(u)))
    vals = {k: float(v) for k, v in zip(keys, p)}
    at_bounds = tuple(
        short_name(k)
        for k in keys
        if _inside(vals[k], *spec.bounds[k], 0.01) != vals[k]
    )
    secs = time.perf_counter() - t0
    log(f"  {reason} after {iterations} iterations ({secs:.0f} s)")
    if at_bounds or ill:
        how = f"at the bounds of {', '.join(at_bounds)}" if at_bounds else "ill-conditioned"
        log(f"  the baseline fit ended {how}; the diagnosis goes on from there")
    return Baseline(prob, u, vals, "fitted", iterations, secs, at_bounds, bool(ill), note)


def refit_baseline(base: Baseline, W_fit, spec: FitSpec, log=print) -> Baseline:
    """The baseline refitted on (cleaned) windows, started from its fitted values (a baseline
    read from a file, or one whose refit fails, stays as it was)."""
    if base.source != "fitted":
        return base
    keys = spec.parameters
    start = np.asarray([base.values[k] for k in keys])
    try:
        res = run_lm(base.prob, start, W_fit, spec)
    except (FitFailed, np.linalg.LinAlgError) as e:
        log(f"  refit stopped ({e}); the baseline stays as it was")
        return base
    p = np.asarray(base.prob.to_params(jnp.asarray(res.state.u)))
    log(f"  {res.reason} after {res.n_iterations} iterations ({res.seconds:.0f} s)")
    return dataclasses.replace(
        base,
        u=res.state.u,
        values={k: float(v) for k, v in zip(keys, p)},
        iterations=base.iterations + res.n_iterations,
        seconds=base.seconds + res.seconds,
    )


def fixed_model(prob, u):
    """The (model, effects) base with the fitted leaves of `u` written in."""
    return prob.build(jnp.asarray(u))


# --------------------------------------------------------------------------------------------
# Where


_HARMONICS = (("f/2", 0.5), ("f", 1.0), ("3f/2", 1.5), ("2f", 2.0), ("3f", 3.0), ("4f", 4.0))


def _harmonic_shares(t, x, f, rate):
    """Least-squares amplitudes of x at the harmonics of f (and a constant): share of x's
    power (mean removed) in each, and in what is left."""
    t = t - t[0]
    cols, names = [np.ones_like(t)], []
    for name, k in _HARMONICS:
        if k * f < 0.45 * rate:
            cols += [np.cos(2 * np.pi * k * f * t), np.sin(2 * np.pi * k * f * t)]
            names.append(name)
    X = np.stack(cols, axis=1)
    coef, *_ = np.linalg.lstsq(X, x, rcond=None)
    # regressors over a short window are not orthogonal: shares are normalised to sum to 1
    out, fitted = {}, X[:, :1] @ coef[:1]
    for i, name in enumerate(names):
        part = X[:, 1 + 2 * i : 3 + 2 * i] @ coef[1 + 2 * i : 3 + 2 * i]
        out[name] = float(np.sum(part**2))
        fitted = fitted + part
    out["rest"] = float(np.sum((x - fitted) ** 2))
    total = sum(out.values()) + 1e-300
    return {k: v / total for k, v in out.items()}


def _groups(d: dict) -> dict:
    return {
        "subharmonic": d.get("f/2", 0.0) + d.get("3f/2", 0.0),
        "fundamental": d.get("f", 0.0),
        "higher_harmonics": d.get("2f", 0.0) + d.get("3f", 0.0) + d.get("4f", 0.0),
        "broadband": d.get("rest", 0.0),
    }


def where_analysis(W, W_noise, model_ch, rt, noise: NoiseModel, scale, ds, spec, freqs, opts,
                   rate, roles):
    """Per run and channel: gap, noise floor, harmonics, phase of the cycle, noise tests.

    `rt` is the whitened, projected residual on `W_noise` (W with the start of each window
    masked; each channel block holds its scored samples first, in time order): white with
    unit variance if the residual is noise alone.
    """
    out = []
    lags = opts["ljung_box_lags"]
    n = W.t.shape[1]
    hc = W.channels.index("head_rel_m") if "head_rel_m" in W.channels else None
    for ri, rid in enumerate(W.run_ids):
        sel = np.flatnonzero(W.run == ri)
        run = ds.run(rid)
        f = freqs[rid]
        for ci, c in enumerate(W.channels):
            res_all, sig_all = [], []
            q_total, dof_total, xc, n_lags = 0.0, 0, 0.0, 1
            h_pow: dict = {}
            cls = {"on_stops": 0.0, "broken_away": 0.0, "contact_mismatch": 0.0}
            cls_n = dict.fromkeys(cls, 0)
            for k in sel:
                m = W.mask[k, ci] > 0
                if m.sum() < 8:
                    continue
                data = W.target[k, ci][m]
                res = model_ch[c][k][m] - data
                res_all.append(res)
                sig_all.append(data)
                mn = W_noise.mask[k, ci] > 0
                pr = rt[k, ci * n : ci * n + int(mn.sum())]
                q_total += ljung_box(pr, lags)
                dof_total += lags
                e2 = float(np.sum((res - res.mean()) ** 2))
                for name, v in _harmonic_shares(W.t[k][m], res, f, rate).items():
                    h_pow[name] = h_pow.get(name, 0.0) + v * e2
                # whitened residual against the ram, lags 0 .. one period
                ram = W.ram[k][mn] - W.ram[k][mn].mean()
                L = int(min(max(rate / max(f, 1e-3), 2), 50, ram.size // 4))
                n_lags = max(n_lags, L + 1)
                nr = float(np.dot(ram, ram))
                if nr > 0:
                    for lag in range(L + 1):
                        rho = float(np.dot(pr[lag:], ram[: ram.size - lag])) / math.sqrt(
                            nr * max(float(np.dot(pr[lag:], pr[lag:])), 1e-300)
                        )
                        xc = max(xc, abs(rho) * math.sqrt(pr.size - lag))
                if hc is not None:
                    hd = W.target[k, hc][m]
                    hm = model_ch["head_rel_m"][k][m]
                    # 4 noise sigma, or a twentieth of the head's motion in this window
                    # (no fixed length: any amplitude)
                    thr = max(4.0 * noise.sigma_out[ri, hc] / scale[hc],
                              0.05 * float(np.sqrt(np.mean((hd - hd.mean()) ** 2))))
                    away_d, away_m = hd < -thr, hm < -thr
                    for name, s_ in (
                        ("on_stops", ~away_d & ~away_m),
                        ("broken_away", away_d & away_m),
                        ("contact_mismatch", away_d != away_m),
                    ):
                        cls[name] += float(np.sum(res[s_] ** 2))
                        cls_n[name] += int(s_.sum())
            if not res_all:
                continue
            res = np.concatenate(res_all)
            sig = np.concatenate(sig_all)
            rms_res = float(np.sqrt(np.mean(res**2)))
            rms_sig = float(np.sqrt(np.mean((sig - sig.mean()) ** 2)))
            sigma_n = float(np.sqrt(noise.variance()[ri, ci])) / scale[ci]
            gap = rms_res / max(rms_sig, 1e-12)
            floor = sigma_n / max(rms_sig, 1e-12)
            excess = math.sqrt(max(gap**2 - floor**2, 0.0))
            p_lb = chi2_sf(q_total, dof_total) if dof_total else 1.0
            # sqrt(n) |rho| ~ |N(0, 1)| for white residuals; Bonferroni over the lags
            p_xc = min(1.0, math.erfc(xc / math.sqrt(2.0)) * n_lags * len(sel))
            tot_h = sum(h_pow.values()) + 1e-300
            h = {k2: v / tot_h for k2, v in h_pow.items()}
            tot_cls = sum(cls.values()) + 1e-300
            out.append(
                {
                    "run": rid,
                    "frequency_hz": run.frequency_hz,
                    "excitation_hz": f,
                    "band": spec.band(run.frequency_hz),
                    "role": roles.get(rid, "fit"),
                    "channel": c,
                    "gap": gap,
                    "noise_floor": floor,
                    "excess_gap": excess,
                    "rms_residual_m": rms_res,
                    "rms_signal_m": rms_sig,
                    "noise_m": {
                        "sensor": float(noise.sigma_out[ri, ci] / scale[ci]),
                        "ram_propagated": float(np.sqrt(noise.gamma_ram[ri, ci, 0]) / scale[ci]),
                        "ram_sensor": float(noise.sigma_ram_m[ri]),
                    },
                    "harmonics": {k2: round(v, 4) for k2, v in h.items()},
                    "components": {k2: round(v, 4) for k2, v in _groups(h).items()},
                    "phase": (
                        {
                            name: {
                                "share": cls[name] / tot_cls,
                                "samples": cls_n[name],
                                "rms_residual_m": (
                                    math.sqrt(cls[name] / cls_n[name]) if cls_n[name] else None
                                ),
                            }
                            for name in cls
                        }
                        if hc is not None
                        else None
                    ),
                    "ljung_box": {"Q": q_total, "dof": dof_total, "p": p_lb},
                    "ram_xcorr": {"max_z": xc, "p": p_xc},
                }
            )
    n_tests = max(len(out), 1)
    alpha = opts["alpha_noise"]
    for e in out:
        e["white"] = bool(e["ljung_box"]["p"] > alpha / n_tests)
        e["uncorrelated_with_ram"] = bool(e["ram_xcorr"]["p"] > alpha / n_tests)
        e["model_error"] = bool(not (e["white"] and e["uncorrelated_with_ram"]))
    return out


# --------------------------------------------------------------------------------------------
# Which: scores


def score_candidates(cands, base_prob, u, V, W, log=print):
    """One forward-mode pass over every window at the fitted baseline: the residual and its
    Jacobians w.r.t. the baseline's fitted leaves (A), the windows' nuisance (B: rates and
    start-position offsets) and every candidate column (E, each amplitude leaf at its off
    value).

    Returns:
        r, A, B, E, ok (see `score_jacobians`) and one (candidate, grid value) per column.
    """
    model, effects0 = fixed_model(base_prob, u)
    effects = list(effects0)
    setters, col_meta = [], []
    for c in cands:
        if c.is_model_leaf:
            off = float(model_leaf(model, c.amplitude.key))
            setters.append((c.amplitude.key, (), off))
            col_meta.append((c, None))
        else:
            slot = len(effects)
            eff = c.bank()
            effects.append(eff)
            shape = tuple(jnp.shape(getattr(eff, c.amplitude.key.split(".")[-1])))
            setters.append((c.amplitude.at(slot), shape, c.amplitude.off))
            for g in c.grid or (None,):
                col_meta.append((c, g))
    prob = eqx.tree_at(lambda p: p.base, base_prob, (model, tuple(effects)))
    t0 = time.perf_counter()
    log(f"score test: {len(col_meta)} columns over {W.n_windows} windows ...")
    out = score_jacobians(prob, u, V, W, setters)
    log(f"  done in {time.perf_counter() - t0:.0f} s")
    return (*out, col_meta)


def column_stats(rt, Et, dof, col_meta, alpha):
    cols = []
    H = np.einsum("kmj,kmj->j", Et, Et)
    g = np.einsum("kmj,km->j", Et, rt)
    sigma2 = float(np.sum(rt * rt)) / dof
    n_cols = len(col_meta)
    crit_two = chi2_1_isf(alpha / n_cols)
    crit_one = chi2_1_isf(2 * alpha / n_cols)
    for j, (c, gval) in enumerate(col_meta):
        Hj = float(H[j])
        if Hj <= 1e-300:
            S, theta = 0.0, 0.0
        else:
            S = float(g[j] ** 2 / Hj / sigma2)
            theta = float(-g[j] / Hj)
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


def refit_order(ranked, Et, top_k, cos_max=0.99):
    """The significant candidates to refit, best score first, at most `top_k`, skipping one
    whose projected column is within `cos_max` (|cosine|) of a candidate already taken: the
    score test cannot tell them apart, the held-out runs would judge the same direction twice
    (a ram delay and a time-base error over windows that start at the same time) and leave
    no room for a distinct candidate."""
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
    return picked


# --------------------------------------------------------------------------------------------
# Which: refits and held-out comparison


def _noise_rss(W: WindowSet, noise: NoiseModel) -> float:
    """Expected residual power of the noise model on a window set (scaled units)."""
    var = noise.variance()
    n = W.mask.sum(axis=2)  # (K, C)
    return float(np.sum(var[W.run] * n))


@dataclasses.dataclass
class Outcome:
    """A model (baseline or augmented) fitted on the training runs and judged on the test."""

    name: str
    prob: object
    u: np.ndarray
    params: dict
    rss: float
    n: int
    gap: float
    by_band: dict
    per_run: dict
    iterations: int
    seconds: float
    model_ch: dict
    V: np.ndarray
    n_state: int = 0  # per-window initial effect states among the nuisance
    # candidate name -> (((Leaf, getter key), ...), offset of its nuisance states or None)
    keymap: dict = dataclasses.field(default_factory=dict)


NUISANCE_ITERATIONS = 20  # per-window refinement of the nuisance with the globals fixed


def harmonic_rates(W: WindowSet, freqs) -> np.ndarray:
    """Start-rate estimates (K, 2) of frame_m and head_rel_m from a least-squares fit of
    each window's data by harmonics of f / 2 (to 4 f) and a line, differentiated at the
    window's start: better than a local polynomial when a window holds few samples per
    period."""
    out = np.array(W.rate0, dtype=float)
    for k in range(W.n_windows):
        f = freqs[W.run_ids[W.run[k]]]
        t = W.t[k] - W.t[k][0]
        for j, c in enumerate(("frame_m", "head_rel_m")):
            if c not in W.channels:
                continue
            ci = W.channels.index(c)
            m = W.mask[k, ci] > 0
            cols, dcols = [np.ones_like(t), t], [0.0, 1.0]
            for h in (0.5, 1.0, 1.5, 2.0, 3.0, 4.0):
                w = 2 * np.pi * h * f
                if h * f < 0.4 / (t[1] - t[0]) and len(cols) + 2 < m.sum() / 3:
                    cols += [np.cos(w * t), np.sin(w * t)]
                    dcols += [0.0, w]
            X = np.stack(cols, axis=1)
            coef, *_ = np.linalg.lstsq(X[m], W.target[k, ci][m], rcond=None)
            out[k, j] = float(np.dot(coef, dcols))
    return out


def _best_start(prob, u, W: WindowSet, starts):
    """Per window, the starting nuisance (of several) with the smallest residual."""
    Wa = window_arrays(W)
    best, cost = None, None
    for V in starts:
        r, ok = residuals(prob, jnp.asarray(u), jnp.asarray(V), Wa)
        c = np.where(np.asarray(ok), np.sum(np.asarray(r) ** 2, axis=1), np.inf)
        if best is None:
            best, cost = np.array(V), c
        else:
            better = c < cost
            best[better], cost[better] = np.asarray(V)[better], c[better]
    return best


def _evaluate(prob, u, W: WindowSet, V0, freqs=None):
    """`fit._run.evaluate` from the better of two rate estimates per window, after a longer
    refinement of the per-window nuisance (4 or more per window here; in impacting regimes
    the default 8 steps can stop short)."""
    if freqs is not None:
        V1 = np.array(V0)
        V1[:, :2] = harmonic_rates(W, freqs)
        V0 = _best_start(prob, u, W, [V0, V1])
    V = fit_nuisance(prob, u, V0, window_arrays(W), iterations=NUISANCE_ITERATIONS)
    return evaluate(prob, u, W, V=V, refine=False)


def _nuisance0(W: WindowSet, n_state: int) -> np.ndarray:
    """Starting nuisance of every diagnosis window: the two rate estimates, zero offsets of
    the two measured start positions (whose sensor noise would otherwise leave a transient
    in every window), then zero initial effect states."""
    return np.concatenate([W.rate0, np.zeros((W.rate0.shape[0], 2 + n_state))], axis=1)


def _fit_and_judge(
    name, prob, start, W_train, W_test, spec, iterations, ds, log, n_state=0, freqs=None
):
    t0 = time.perf_counter()
    sp = dataclasses.replace(spec, max_iterations=iterations)
    u0 = np.asarray(prob.from_params(jnp.asarray(start)))
    V0 = _nuisance0(W_train, n_state)
    if freqs is not None:
        V1 = np.array(V0)
        V1[:, :2] = harmonic_rates(W_train, freqs)
        V0 = _best_start(prob, u0, W_train, [V0, V1])
    state = LMState(u=u0, V=V0, lam=1e-2, iteration=0, cost=math.nan, history=[])
    res = run_lm(prob, start, W_train, sp, state=state)
    u = res.state.u
    ev = _evaluate(prob, u, W_test, _nuisance0(W_test, n_state), freqs)
    r, _ = residuals(prob, jnp.asarray(u), jnp.asarray(ev.V), window_arrays(W_test))
    rss = float(np.sum(np.asarray(r) ** 2))
    n = int(W_test.mask.sum())
    p = np.asarray(prob.to_params(jnp.asarray(u)))
    params = {str(k): float(v) for k, v in zip(prob.getters.items, p)}
    secs = time.perf_counter() - t0
    log(f"  {name}: {res.n_iterations} iterations, held-out gap {total_gap(ev):.4f} ({secs:.0f} s)")
    return Outcome(
        name,
        prob,
        u,
        params,
        rss,
        n,
        total_gap(ev),
        band_gaps(spec, ds, ev),
        ev.per_run,
        res.n_iterations,
        secs,
        ev.model,
        ev.V,
        n_state,
    )


def _inside(x, lo, hi, margin):
    """x clipped into [lo, hi] shrunk by `margin` of the log-range at each end (the fit's
    bounded log space saturates at the bounds themselves)."""
    a, b = math.log(lo), math.log(hi)
    x = max(float(x), 1e-300)
    return float(math.exp(min(max(math.log(x), a + margin * (b - a)), b - margin * (b - a))))


@dataclasses.dataclass(frozen=True)
class Part:
    """One effect of a joint refit: its candidate, the starting values of its leaves
    (amplitude, then extras; leaf space) and the grid value its effect is built with."""

    cand: object
    leaves: tuple
    grid: float | None = None


def part_from_column(c, col) -> Part:
    """A candidate started from its score column: the one-step estimate of its amplitude,
    a mode's frequency at the best grid point, any other extra leaf at its off value."""
    a = c.amplitude
    vals = [_inside(col["one_step_leaf"], a.lo, a.hi, 0.02)]
    for j, e in enumerate(c.extra):
        g = col["grid_value"] if (c.grid and j == 0) else e.off
        vals.append(_inside(g, e.lo, e.hi, 0.01))
    return Part(c, tuple(vals), col["grid_value"])


def part_from_outcome(part: Part, o: Outcome) -> Part:
    """The same effect started where a refit left it."""
    leaves, _ = o.keymap[part.cand.name]
    vals = tuple(_inside(o.params[k], lf.lo, lf.hi, 0.005) for lf, k in leaves)
    grid = vals[1] if part.cand.grid else part.grid
    return Part(part.cand, vals, grid)


def refit_joint(parts, base_model, base_keys, base_vals, spec, prep_like, W_train, W_test,
                ds, opts, options, log, freqs=None):
    """Refit the baseline parameters together with every effect of `parts` on W_train
    (effects with per-window state nuisance first, so their states lead the nuisance);
    judge on W_test."""
    keys = list(base_keys)
    bounds = [spec.bounds[k] for k in keys]
    start = [base_vals[k] for k in keys]
    effects, keymap, n_state = [], {}, 0
    for p in sorted(parts, key=lambda q: 0 if q.cand.state_nuisance else 1):
        c = p.cand
        leaves = (c.amplitude, *c.extra)
        if c.is_model_leaf:
            ks = [lf.key for lf in leaves]
        else:
            slot = len(effects)
            effects.append(c.single(p.leaves[0], p.grid))
            ks = [lf.at(slot) for lf in leaves]
        keymap[c.name] = (tuple(zip(leaves, ks)), n_state if c.state_nuisance else None)
        n_state += c.state_nuisance
        keys += ks
        bounds += [(lf.lo, lf.hi) for lf in leaves]
        start += list(p.leaves)
    prob = _problem(base_model, tuple(effects), keys, bounds, prep_like, options)
    o = _fit_and_judge(
        " + ".join(p.cand.name for p in parts),
        prob,
        np.asarray(start),
        W_train,
        W_test,
        spec,
        opts["refit_iterations"],
        ds,
        log,
        n_state=n_state,
        freqs=freqs,
    )
    o.keymap = keymap
    return o


def refit_validity(c, o: Outcome, W_test: WindowSet, freqs) -> str | None:
    """None for a genuine refit of candidate `c` (one effect of the refit `o`); else why its
    held-out improvement cannot be credited to the effect: its amplitude ended at a bound
    (its physical end excepted), or (effects with per-window initial states) the initial
    deflections fitted on the held-out windows exceed what the base motion could drive:
    3 x A x the largest steady-state gain w_e^2 / |w^2 - w_e^2 + 2 i zeta w w_e| over the
    window's excitation harmonics w_e (f/2 to 3f), A its largest measured displacement (with
    a tiny modal mass, a huge free oscillation per window fits anything)."""
    leaves, s0 = o.keymap[c.name]
    a, akey = leaves[0]
    leaf = o.params[akey]
    if leaf <= _inside(a.lo, a.lo, a.hi, 0.01) or (
        leaf >= _inside(a.hi, a.lo, a.hi, 0.01) and not a.hi_is_physical
    ):
        return f"{a.name} ended at its bound"
    if s0 is not None:
        w = 2 * np.pi * o.params[leaves[1][1]]
        for k in range(W_test.n_windows):
            amp = float(np.max(np.abs(W_test.target[k]))) + 1e-12
            f = freqs[W_test.run_ids[W_test.run[k]]]
            we = 2 * np.pi * f * np.array([0.5, 1.0, 2.0, 3.0])
            gain = we**2 / np.abs(w**2 - we**2 + 2j * _effects.MODE_ZETA * w * we)
            q_max = 3.0 * amp * float(np.max(gain))
            if abs(o.V[k, 4 + s0]) > q_max or abs(o.V[k, 5 + s0]) > w * q_max:
                return "initial deflection fitted beyond what the excitation drives"
    return None


def split_test(prep, ds, opts):
    """Training and test runs for the refit comparison.

    Test: `diagnose.test_hz` when given; else every second held-out run in frequency order
    (so both halves span the band); with fewer than two held-out runs, every second run of
    all runs. Training: every other run (the config's fitted runs among them).
    """
    freq = {r.id: r.frequency_hz for r in ds.runs}
    if opts.get("test_hz"):
        test = [r.id for r in ds.runs if any(abs(r.frequency_hz - h) < 1e-6 for h in
                                             opts["test_hz"])]
        if not test:
            raise InputError(
                f"diagnose.test_hz {opts['test_hz']} names no run (runs are at "
                f"{sorted(set(freq.values()))} Hz)",
                where="diagnose.test_hz",
            )
    else:
        held = sorted(prep.heldout_ids, key=lambda r: freq[r])
        pool = held if len(held) >= 2 else sorted(freq, key=lambda r: freq[r])
        test = pool[1::2]
    train = [r.id for r in ds.runs if r.id not in test]
    if not train:
        raise InputError("no run left to train on after the test split", where="diagnose")
    return train, test


# --------------------------------------------------------------------------------------------
# The whole diagnosis


def remove_lines(ds, spec, freqs, opts):
    """Mains lines (`fit._noise.find_lines`) in the fitted channels and the ram: the `where`
    entries, and the dataset with them removed."""
    channels = [c for c in (*spec.channels, "ram_m") if all(c in r.channels for r in ds.runs)]
    entries, corr = _noise.find_lines(ds, freqs, channels=channels, alpha=opts["alpha_noise"])
    return entries, _noise.clean_dataset(ds, corr)


def remove_drift(ds, W, model_ch, noise: NoiseModel, scale, opts):
    """Slow drift (`fit._noise.residual_drift`) at the baseline: the `where` entries, and the
    dataset with it removed (unchanged when none)."""
    spans = {r.id: (float(r.t_s[0]), float(r.t_s[-1])) for r in ds.runs}
    sigma = {c: float(np.median(noise.sigma_out[:, ci])) / scale[ci]
             for ci, c in enumerate(W.channels)}
    entries, corr = _noise.residual_drift(W, model_ch, spans, sigma_m=sigma,
                                          alpha=opts["alpha_noise"])
    return entries, _noise.clean_dataset(ds, _noise.drift_series(ds, corr))


def _entry(cands, cand, col, o, prev, before, noise_rss, W_test, freqs, spec, opts):
    """One ranking entry: the candidate's score and, when refitted (outcome `o`, with the
    effects chosen before it), how far it got against the model before it (`prev`) and
    against the baseline (`before`)."""
    entry = {
        "effect": cand.name,
        "title": cand.title,
        "score": col["score"],
        "p_value": col["p_value"],
        "significant": col["significant"],
        "critical_score": col["critical"],
        "admissible_sign": col["admissible"],
        "best_grid_hz": col["grid_value"],
        "one_step": {
            "name": cand.amplitude.name,
            "value": col["one_step_value"],
            "unit": cand.amplitude.unit,
        },
        "refitted": o is not None,
        "heldout_gap_before": prev.gap if prev is not None else None,
        "heldout_gap_after": o.gap if o is not None else None,
    }
    if o is None:
        return entry
    invalid = None
    for name in o.keymap:  # every effect of the joint refit must stay genuine
        invalid = invalid or refit_validity(_effects.by_name(cands, name), o, W_test, freqs)
    k_extra = 1 + len(cand.extra)
    # the per-window initial effect states fitted on the held-out windows count too
    k_pen = k_extra + cand.state_nuisance * W_test.n_windows
    e_before = max(before.rss - noise_rss, 0.0)
    e_prev = max(prev.rss - noise_rss, 0.0)
    e_after = max(o.rss - noise_rss, 0.0)
    leaves, _ = o.keymap[cand.name]
    entry.update(
        {
            "explained_fraction": (e_before - e_after) / e_before if e_before > 0 else 0.0,
            "share_of_excess": (e_prev - e_after) / e_before if e_before > 0 else 0.0,
            "heldout_rss_ratio": o.rss / prev.rss,
            "penalised_improvement": o.n * math.log(prev.rss / max(o.rss, 1e-300))
            - k_pen * math.log(o.n),
            # a drop the noise floor's error could make, or a sliver of the excess, is no
            # evidence for naming one more effect
            "margin_ok": bool(prev.rss - o.rss >= opts["step_margin"] * noise_rss)
            and (e_before <= 0 or (e_prev - e_after) / e_before >= opts["min_effect_share"]),
            "added_parameters": k_extra,
            "penalised_parameters": k_pen,
            "fitted": {lf.name: {"value": lf.physical(o.params[k]), "unit": lf.unit}
                       for lf, k in leaves},
            "baseline_refitted": {short_name(k): o.params[k] for k in spec.parameters},
            "heldout_by_band_after": o.by_band,
            "valid": invalid is None,
            "invalid_because": invalid,
        }
    )
    return entry


def select_effect(ranking):
    """The effect to add at one step of the sequential selection, or None: among the valid
    refits whose held-out penalised improvement over the model before them is positive and
    whose drop in held-out residual power clears the noise margin (`margin_ok`), the one
    with the largest penalised improvement."""
    good = [
        e
        for e in ranking
        if e["refitted"] and e["valid"] and e["penalised_improvement"] > 0 and e["margin_ok"]
    ]
    return max(good, key=lambda e: e["penalised_improvement"]) if good else None


def decide(noise_ok, any_sig, judged, gap_on_test, effects, explained_fraction):
    """The verdict and the chosen effects.

    Arguments:
        noise_ok: every run-channel passed the noise tests.
        any_sig: some candidate's score is significant.
        judged: the held-out comparison ran; gap_on_test: it confirmed a gap.
        effects: the effects added one after another (`select_effect` at each step), each
            with `effect` and `explained_fraction`, the share of the baseline's excess
            held-out power that it and those before it remove together.
        explained_fraction: the share of the excess the combination must remove.
    """
    if (noise_ok and not any_sig) or (judged and not gap_on_test):
        # white residuals and no score significant; or whatever the noise tests or the scores
        # flagged, the held-out runs do not confirm it (their residual power is the noise
        # model's): the held-out comparison is the arbiter of both screens
        return "no_significant_gap", []
    if effects and gap_on_test and effects[-1]["explained_fraction"] >= explained_fraction:
        return "explained", [e["effect"] for e in effects]
    return "unexplained", []


def rescore(o, cands, W_all, noise, freqs, opts, log):
    """The score test re-run at an augmented model `o` (fitted on the training runs) over
    every window, for the candidates not yet in it; whitened by the baseline's noise model.
    Returns (ranked families, projected columns)."""
    ev = _evaluate(o.prob, o.u, W_all, _nuisance0(W_all, o.n_state), freqs)
    W_score = _skip_start(W_all, opts["score_skip_fraction"])
    r, A, B, E, ok, col_meta = score_candidates(cands, o.prob, o.u, ev.V, W_score, log)
    bad = ~np.asarray(ok)
    if bad.any():  # windows the augmented model cannot simulate drop out of the test
        log(f"  {int(bad.sum())} windows could not be simulated; left out of the score test")
        for x in (r, A, B, E):
            x[bad] = 0.0
    rw, Aw, Bw, Ew = whiten(W_score, noise, r, A, B, E)
    n = int(W_score.mask[~bad].sum())
    rt, Et, dof = project(rw, Aw, Bw, Ew, n)
    cols, _ = column_stats(rt, Et, dof, col_meta, opts["alpha"])
    return rank_families(cols, cands), Et


def sequential(ctx, ranked, Et, cands, before, noise_rss, log):
    """Add effects one after another while the held-out runs confirm each (docs/diagnose.md).

    `ctx` holds what every refit needs (model0, spec, prep, W_train, W_test, W_all, noise,
    ds, opts, options, freqs). Returns (steps: the ranking entries of every step, effects:
    the chosen effects in order, final: the outcome with all of them, or `before`)."""
    opts = ctx["opts"]
    spec = ctx["spec"]
    steps, effects, parts, prev = [], [], [], before
    for step in range(opts["max_effects"]):
        if step > 0:
            if max(prev.rss - noise_rss, 0.0) <= opts["min_excess_fraction"] * prev.rss:
                break  # what is left is noise
            left = [c for c in cands if c.name not in {p.cand.name for p in parts}]
            names = ", ".join(e["effect"] for e in effects)
            log(f"step {step + 1}: score test at the model with {names} ...")
            ranked, Et = rescore(prev, left, ctx["W_all"], ctx["noise"], ctx["freqs"], opts, log)
        outcomes = {}
        base_vals = {k: prev.params[k] for k in spec.parameters} if step else ctx["base_values"]
        for col in refit_order(ranked, Et, opts["top_k"]):
            cand = _effects.by_name(cands, col["effect"])
            try:
                o = refit_joint(
                    [*parts, part_from_column(cand, col)], ctx["model0"], spec.parameters,
                    base_vals, spec, ctx["prep"], ctx["W_train"], ctx["W_test"], ctx["ds"],
                    opts, ctx["options"], log, ctx["freqs"],
                )
            except FitFailed as e:
                log(f"  {cand.name}: refit failed ({e})")
                continue
            outcomes[cand.name] = o
        ranking = [
            _entry(cands, _effects.by_name(cands, col["effect"]), col, outcomes.get(col["effect"]),
                   prev, before, noise_rss, ctx["W_test"], ctx["freqs"], spec, opts)
            for col in ranked
        ]
        steps.append(ranking)
        best = select_effect(ranking)
        if best is None:
            break
        o = outcomes[best["effect"]]
        parts = [part_from_outcome(p, o) for p in parts]
        parts.append(part_from_outcome(Part(_effects.by_name(cands, best["effect"]), ()), o))
        effects.append(
            {
                "effect": best["effect"],
                "title": best["title"],
                "step": step + 1,
                "score": best["score"],
                "share_of_excess": best["share_of_excess"],
                "explained_fraction": best["explained_fraction"],
                "heldout_gap_after": o.gap,
                "penalised_improvement": best["penalised_improvement"],
                "fitted": {name: dict(_entry_fitted(lv, o)) for name, lv in o.keymap.items()},
            }
        )
        prev = o
    return steps, effects, prev


def _entry_fitted(keymap_value, o):
    leaves, _ = keymap_value
    for lf, k in leaves:
        yield lf.name, {"value": lf.physical(o.params[k]), "unit": lf.unit}


def diagnose(
    cfg, spec: FitSpec, ds, *, fitted=None, log=print, opts=None, only=None, refit=True
) -> dict:
    """Run the diagnosis; return the JSON document (docs/diagnose.md), with the arrays the
    report's figures need under the private key "_arrays".

    Arguments:
        cfg: the `Config`; spec: its `FitSpec`; ds: the `Dataset`.
        fitted: a `fitted.json` to read the baseline from instead of fitting it.
        log: progress sink (one line per call).
        opts: options (`parse_options`), default `DEFAULTS`.
        only: restrict the catalogue to these candidate names (tests, benchmarks).
        refit: False stops after the score test (no held-out comparison; a gap is then
            reported as "unexplained").
    """
    t_start = time.perf_counter()
    opts = dict(DEFAULTS if opts is None else opts)
    burn = opts["burn_in_s"]
    options = window_solver_options(spec.window_s + burn)
    freqs = {r.id: estimate_frequency(r) for r in ds.runs}
    # mains lines found on the recorded traces and removed first (drift: after the baseline)
    artefacts, ds = remove_lines(ds, spec, freqs, opts)
    prep = prepare(spec, ds)
    rate = spec.rate_hz or float(min(r.sample_rate_hz for r in ds.runs))
    roles = {r: "fit" for r in prep.fit_ids} | {r: "heldout" for r in prep.heldout_ids}
    W_fit = _cut(spec, ds, prep.fit_ids, rate, burn)
    base = baseline_fit(cfg, prep, W_fit, options, fitted=fitted, log=log)
    W_all = concat_windows(W_fit, _cut(spec, ds, prep.heldout_ids, rate, burn))
    log(f"nuisance rates and noise model on {W_all.n_windows} windows of {len(ds.runs)} runs ...")
    ev_all = _evaluate(base.prob, base.u, W_all, _nuisance0(W_all, 0), freqs)
    V_all = ev_all.V
    recorder = _recorder.detect(
        [(ds.run(rid).channel("ram_m"), rf) for rid, rf in zip(W_all.run_ids, W_all.ram_fits)]
    )
    if recorder is not None and recorder.detected:
        log(f"recorder filter in the ram's noise: power {recorder.top_gain2:.2g} of its"
            f" passband at the top of the band; sensor noise coloured by it")
    noise = noise_model(base.prob, base.u, V_all, W_all, freqs, rate, opts, ev_all.model,
                        recorder=recorder)
    drift, ds_clean = remove_drift(ds, W_all, ev_all.model, noise, prep.scale, opts)
    if drift:
        # the drift removed, the baseline refitted from where it was, and looked at again
        log(f"drift in {len(drift)} run-channels removed; baseline refitted ...")
        artefacts, ds = artefacts + drift, ds_clean
        prep = dataclasses.replace(prepare(spec, ds), scale=prep.scale)  # the same units
        W_fit = _cut(spec, ds, prep.fit_ids, rate, burn)
        base = refit_baseline(base, W_fit, spec, log)
        W_all = concat_windows(W_fit, _cut(spec, ds, prep.heldout_ids, rate, burn))
        ev_all = _evaluate(base.prob, base.u, W_all, _nuisance0(W_all, 0), freqs)
        V_all = ev_all.V
        noise = noise_model(base.prob, base.u, V_all, W_all, freqs, rate, opts, ev_all.model,
                            recorder=recorder)

    # ---- which (score pass); its projected residual also feeds the noise tests
    model0, _ = fixed_model(base.prob, base.u)
    grid = _effects.mode_grid(min(freqs.values()), max(freqs.values()), rate, opts["grid_ratio"])
    cands = _effects.catalogue(
        model0, height=prep.height, grid=grid, fitted_keys=spec.parameters, rate_hz=rate
    )
    if only is not None:
        cands = [c for c in cands if c.name in only]
    W_score = _skip_start(W_all, opts["score_skip_fraction"])
    r, A, B, E, ok, col_meta = score_candidates(cands, base.prob, base.u, V_all, W_score, log)
    if not np.all(ok):
        bad = sorted({W_all.run_ids[W_all.run[k]] for k in np.flatnonzero(~ok)})
        raise InputError(
            f"the fitted model could not be simulated in {int(np.sum(~ok))} windows (runs"
            f" {', '.join(bad)})",
            where=str(ds.root or ds.name),
        )
    rw, Aw, Bw, Ew = whiten(W_score, noise, r, A, B, E)
    rt, Et, dof = project(rw, Aw, Bw, Ew, int(W_score.mask.sum()))
    cols, sigma2 = column_stats(rt, Et, dof, col_meta, opts["alpha"])
    ranked = rank_families(cols, cands)

    # ---- where
    scale = np.asarray(prep.scale)
    fit_gap = _pooled_gap(ev_all, prep.fit_ids)
    where_all = where_analysis(
        W_all, W_score, ev_all.model, rt, noise, scale, ds, spec, freqs, opts, rate, roles
    )
    noise_ok = all(not e["model_error"] for e in where_all)
    any_sig = any(c["significant"] for c in ranked)

    # ---- which: refits on the training runs, judged on the test runs, one effect after
    # another
    train_ids, test_ids = split_test(prep, ds, opts)
    W_train = _cut(spec, ds, train_ids, rate, burn)
    W_test = _cut(spec, ds, test_ids, rate, burn)
    before = None
    noise_rss_test = None
    steps, effects, final = [], [], None
    if refit and (not noise_ok or any_sig):
        log(f"refits on {len(train_ids)} runs, judged on held-out {', '.join(test_ids)} ...")
        before = _fit_and_judge(
            "baseline",
            base.prob,
            np.asarray([base.values[k] for k in spec.parameters]),
            W_train,
            W_test,
            spec,
            opts["refit_iterations"],
            ds,
            log,
            freqs=freqs,
        )
        noise_test = noise_model(
            before.prob, before.u, before.V, W_test, freqs, rate, opts, before.model_ch,
            recorder=recorder,
        )
        noise_rss_test = _noise_rss(W_test, noise_test)
        ctx = dict(
            model0=model0, spec=spec, prep=prep, W_train=W_train, W_test=W_test, W_all=W_all,
            noise=noise, ds=ds, opts=opts, options=options, freqs=freqs,
            base_values=base.values,
        )
        steps, effects, final = sequential(ctx, ranked, Et, cands, before, noise_rss_test, log)

    # ---- judge
    excess_before = max(before.rss - noise_rss_test, 0.0) if before is not None else None
    if steps:
        ranking = steps[0]
    else:
        ranking = [
            _entry(cands, _effects.by_name(cands, col["effect"]), col, None, None, None, None,
                   W_test, freqs, spec, opts)
            for col in ranked
        ]
    gap_on_test = (
        before is not None and excess_before > opts["min_excess_fraction"] * before.rss
    )
    verdict, chosen = decide(
        noise_ok, any_sig, before is not None, gap_on_test, effects, opts["explained_fraction"]
    )
    for rk in steps or [ranking]:
        # refitted first (by penalised held-out improvement), then the rest by score
        rk.sort(
            key=lambda e: (
                (0 if e["valid"] else 1, -e["penalised_improvement"])
                if e["refitted"]
                else (2, -e["score"])
            )
        )
    after = final if effects else None
    where_sig = sorted((e for e in where_all if e["model_error"]), key=lambda e: -e["excess_gap"])
    for e in artefacts:
        log(f"  artefact: {e['what']} in {e['channel']}"
            + (f" at {e['frequency_hz']:g} Hz" if e["frequency_hz"] else f" (run {e['run']})")
            + f", {e['amplitude_m'] * 1e6:.1f} um")
    doc = {
        "format": "pantojax-diagnose/1",
        "verdict": verdict,
        "where": artefacts + [
            {
                "kind": "model_error",
                "run": e["run"],
                "frequency_hz": e["frequency_hz"],
                "channel": e["channel"],
                "gap": e["gap"],
                "excess_gap": e["excess_gap"],
                "noise_floor": e["noise_floor"],
                "role": e["role"],
                "dominant": max(e["components"], key=e["components"].get),
            }
            for e in where_sig
        ],
        "ranking": ranking,
        "chosen": chosen,
        "effects": [
            {k: e[k] for k in ("effect", "share_of_excess", "heldout_gap_after", "title",
                               "step", "score", "explained_fraction", "penalised_improvement",
                               "fitted")}
            for e in effects
        ],
        "steps": [
            [
                {k: e.get(k) for k in ("effect", "score", "significant", "refitted", "valid",
                                       "share_of_excess", "explained_fraction",
                                       "heldout_gap_after", "penalised_improvement",
                                       "margin_ok", "invalid_because")}
                for e in rk if e["significant"] or e["refitted"]
            ]
            for rk in steps
        ],
        "heldout_gap_before": before.gap if before is not None else None,
        "heldout_gap_after": (after or before).gap if before is not None else None,
        "heldout": {
            "runs": list(test_ids),
            "training_runs": list(train_ids),
            "noise_floor_gap": (
                math.sqrt(noise_rss_test / max(_signal_power(W_test, scale), 1e-300))
                if noise_rss_test is not None
                else None
            ),
            "excess_power_fraction_before": (
                excess_before / before.rss if before is not None else None
            ),
            "by_band_before": before.by_band if before is not None else None,
            "by_band_after": after.by_band if after is not None else None,
            "per_run_before": before.per_run if before is not None else None,
            "per_run_after": after.per_run if after is not None else None,
        },
        "gap_map": where_all,
        "noise": {
            "consistent_with_noise": noise_ok,
            "run_channels_with_model_error": sum(e["model_error"] for e in where_all),
            "run_channels": len(where_all),
        },
        "scores": {
            "columns": cols,
            "n_columns": len(cols),
            "residual_variance_ratio": sigma2,
            "dof": dof,
            "mode_grid_hz": list(grid),
        },
        "baseline": {
            "source": base.source,
            "parameters": {short_name(k): v for k, v in base.values.items()},
            "iterations": base.iterations,
            "seconds": base.seconds,
            "fit_runs": list(prep.fit_ids),
            "heldout_runs": list(prep.heldout_ids),
            "gap_all_runs": total_gap(ev_all),
            "gap_fit_runs": fit_gap,
            "at_bounds": list(base.at_bounds),
            "ill_conditioned": base.ill_conditioned,
            "note": base.note,
            "by_band_all_runs": band_gaps(spec, ds, ev_all),
        },
        "recorder_filter": recorder.summary() if recorder is not None else None,
        "thresholds": dict(opts),
        "dataset": {"path": str(spec.dataset), "name": ds.name, "synthetic": ds.synthetic},
        "config": cfg.path,
        "wall_time_s": time.perf_counter() - t_start,
    }
    doc["_arrays"] = {
        "W_all": W_all,
        "model_all": ev_all.model,
        "W_test": W_test,
        "before": before,
        "after": after,
        "freqs": freqs,
    }
    return doc


def _pooled_gap(ev, ids):
    """Relative gap pooled over the runs `ids` (all channels)."""
    rows = [s for rid in ids for s in ev.per_run.get(rid, {}).values()]
    tr = sum(s["rms_residual_m"] ** 2 for s in rows)
    ts = sum(s["rms_signal_m"] ** 2 for s in rows)
    return math.sqrt(tr / max(ts, 1e-30))


def _signal_power(W, scale):
    tot = 0.0
    for ci in range(len(W.channels)):
        m = W.mask[:, ci] > 0
        for k in range(W.t.shape[0]):
            x = W.target[k, ci][m[k]] * scale[ci]
            tot += float(np.sum((x - x.mean()) ** 2))
    return tot
