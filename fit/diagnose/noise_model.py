"""The noise model: white sensor noise on each response channel plus the ram sensor's noise
propagated through the fitted model (the model is driven by the *measured* ram, so its
noise reaches the residual, filtered by the rig's dynamics: colored, not white); the
recorder's mains lines and drift removed from the data."""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from .._loss import (
    window_arrays,
    window_channels,
)
from .._ram import noise_sigma
from .._windows import WindowSet
from . import drift as _drift
from . import noise as _noise
from . import recorder as _recorder

RECORDER_LAGS = 30  # Parzen lag window of the recorder-coloured autocovariance

@dataclasses.dataclass
class NoiseModel:
    """Per run (index) and channel (index), in the residual's scaled units.

    sigma_out: sensor noise sd (difference-based estimate on the residual).
    gamma_ram: autocovariance (lags 0 .. n-1) of the ram noise's response, by Monte Carlo.
    sigma_ram_m: the ram sensor's noise, m (per run).
    acov_out: autocovariance (lags 0 .. n-1) of the sensor noise (`fit.diagnose.noise.sensor_acov`:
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

    `recorder`: the recorder filter seen in the ram's noise (`fit.diagnose.recorder.detect`);
    with `noise_spectrum: auto` and a filter detected, the sensor noise is coloured by it and
    the ram sensor's sigma is its passband level."""
    Wa = window_arrays(W)
    if model_ch is None:
        model_ch, _ = window_channels(prob, jnp.asarray(u), jnp.asarray(V), Wa)
        model_ch = {k: np.asarray(v) for k, v in model_ch.items()}
    scale = np.asarray(prob.scale)
    order = opts.noise_difference_order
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
    filtered = (opts.noise_spectrum == "auto" and recorder is not None
                and recorder.detected)
    if filtered:
        # the ram's noise where the rig responds, not the filter's tail
        s_ram = np.full_like(s_ram, recorder.passband_sigma_m)
    gamma = np.zeros((R, C, n))
    counts = np.zeros((R, C))
    d_ram = np.zeros((R, C))  # what the difference estimator sees of the ram noise's response
    rng = np.random.default_rng(0)  # fixed: the noise floor is reproducible
    if np.any(s_ram > 0):
        for _ in range(int(opts.noise_realisations)):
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
    if opts.noise_spectrum == "estimated":
        acov = _sensor_spectra(W, model_ch, scale, sigma_out, gamma)
    elif filtered:
        acov = _recorder_spectra(W, model_ch, scale, sigma_out, recorder)
    if acov is not None:
        sigma_out = np.sqrt(acov[..., 0])
    return NoiseModel(sigma_out, gamma, s_ram, acov)


def _sensor_spectra(W: WindowSet, model_ch, scale, sigma_out, gamma):
    """Per channel, the sensor noise's autocovariance from the residual's robust spectrum
    (`fit.diagnose.noise.sensor_acov`; the same sensor in every run), or None when every channel's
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
    (`fit.diagnose.recorder.channel_spectrum`, from the residual's complete windows of every
    run); a channel with too few windows keeps its white, difference-based sigma."""
    R, C, n = len(W.run_ids), len(W.channels), W.t.shape[1]
    out = np.zeros((R, C, n))
    out[..., 0] = sigma_out**2
    for ci, c in enumerate(W.channels):
        full = [k for k in range(W.n_windows) if np.all(W.mask[k, ci] > 0)]
        S = _recorder.channel_spectrum(
            [(model_ch[c][k] - W.target[k, ci]) * scale[ci] for k in full], recorder
        )
        if S is not None:
            out[:, ci] = _noise.acov_from_spectrum(S, n, max_lag=RECORDER_LAGS)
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


def _noise_rss(W: WindowSet, noise: NoiseModel) -> float:
    """Expected residual power of the noise model on a window set (scaled units)."""
    var = noise.variance()
    n = W.mask.sum(axis=2)  # (K, C)
    return float(np.sum(var[W.run] * n))


def remove_lines(ds, spec, freqs, opts):
    """Mains lines (`fit.diagnose.noise.find_lines`) in the fitted channels and the ram: the `where`
    entries, and the dataset with them removed."""
    channels = [c for c in (*spec.channels, "ram_m") if all(c in r.channels for r in ds.runs)]
    entries, corr = _noise.find_lines(ds, freqs, channels=channels, alpha=opts.alpha_noise)
    return entries, _noise.clean_dataset(ds, corr)


def remove_record_drift(ds, spec, freqs, opts):
    """Slow drift seen in the recorded traces themselves (`fit.diagnose.drift.find_drift`:
    the run's harmonics and a slow polynomial together, after the fit's start skip) in the
    fitted channels and the ram: the `where` entries, the dataset with it removed, and the
    (run id, channel) pairs looked at."""
    channels = [c for c in (*spec.channels, "ram_m") if all(c in r.channels for r in ds.runs)]
    entries, corr, examined = _drift.find_drift(ds, freqs, channels=channels,
                                                skip_s=spec.skip_s, alpha=opts.alpha_noise)
    return entries, _noise.clean_dataset(ds, corr), examined


def remove_drift(ds, W, model_ch, noise: NoiseModel, scale, opts, offsets=False,
                 offsets_only=()):
    """Sensor offsets and slow drift (`fit.diagnose.drift.residual_drift`) at the baseline:
    the `where` entries, and the dataset with them removed (unchanged when none)."""
    spans = {r.id: (float(r.t_s[0]), float(r.t_s[-1])) for r in ds.runs}
    sigma = {c: float(np.median(noise.sigma_out[:, ci])) / scale[ci]
             for ci, c in enumerate(W.channels)}
    entries, corr = _drift.residual_drift(W, model_ch, spans, sigma_m=sigma,
                                          alpha=opts.alpha_noise, offsets=offsets,
                                          offsets_only=offsets_only)
    return entries, _noise.clean_dataset(ds, _drift.drift_series(ds, corr))
