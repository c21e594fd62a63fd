"""Small statistics of the diagnosis (no scipy at run time)."""

from __future__ import annotations

import math
import statistics

import numpy as np

from .._ram import peak_frequency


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


def pooled_gap(ev, ids):
    """Relative gap pooled over the runs `ids` (all channels)."""
    rows = [s for rid in ids for s in ev.per_run.get(rid, {}).values()]
    tr = sum(s["rms_residual_m"] ** 2 for s in rows)
    ts = sum(s["rms_signal_m"] ** 2 for s in rows)
    return math.sqrt(tr / max(ts, 1e-30))


def signal_power(W, scale):
    """Power of the windows' targets about each window's mean, in scaled units."""
    tot = 0.0
    for ci in range(len(W.channels)):
        m = W.mask[:, ci] > 0
        for k in range(W.t.shape[0]):
            x = W.target[k, ci][m[k]] * scale[ci]
            tot += float(np.sum((x - x.mean()) ** 2))
    return tot
