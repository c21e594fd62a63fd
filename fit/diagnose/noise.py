"""Recorder artefacts and the sensor noise's spectrum (docs/diagnose.md, "Artefacts").

Every real recorder has an anti-alias filter (the sensor noise is coloured, not white),
an A/D converter (quantisation: white, LSB^2 / 12), mains pickup at 50 or 60 Hz and slow
drift. None of these is physics, and none may be read as model error:

- `sensor_acov`: the sensor noise's autocovariance from a robust, smoothed periodogram of the
  residual with the excitation's harmonics projected out (median over all windows of all runs
  at each frequency, so a run's own harmonics, at different frequencies in each run, do not
  enter it), its level anchored to the difference-based estimate (robust to low-frequency
  model error); white when the data show no colour.
- `find_lines`: mains lines (50 or 60 Hz and their harmonics, at a frequency refined per
  channel), estimated per run and channel on the recorded traces by least squares together
  with the run's harmonics of f / 2 near the line and up to 4 f and a cubic trend, kept when
  significant against the local noise level, and removed from the data before anything else.
- `residual_drift`: slow drift, a quadratic in time per run and channel through the
  baseline's residual on the run's windows (a slow physical motion is in the model, so not there),
  removed and the baseline refitted.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .._ram import band_sigma, lsq
from .._stats import chi2_sf

MAINS_HZ = (50.0, 60.0)
LINE_SEARCH_HZ = 0.5  # mains frequency searched within +- this of 50 / 60 Hz
DRIFT_DEGREE = 3
MIN_LINE_TO_NOISE = 0.2  # a line smaller than this share of the noise sd is not reported
_NEAR_HZ = 10.0  # harmonics of the run within this of a line enter its regression


def robust_spectrum(series):
    """Median periodogram (Hann taper; white noise of variance s^2 -> s^2) over equal-length
    series, each with its mean and linear trend removed, smoothed over 5 bins. The median
    over windows of all runs at each frequency leaves out what only a few windows have there:
    each run's harmonics lie at its own frequencies. Returns the spectrum on rfftfreq(n) and
    the number of series used."""
    P = []
    for x in series:
        n = x.size
        s = np.arange(n) - (n - 1) / 2
        r = x - x.mean() - s * (np.dot(s, x) / np.dot(s, s))
        w = np.hanning(n)
        P.append(np.abs(np.fft.rfft(r * w)) ** 2 / float(np.sum(w * w)))
    if not P:
        return None, 0
    P = np.asarray(P)
    S = np.median(P, axis=0) / median_exp(len(P)) if len(P) >= 5 else np.mean(P, axis=0)
    # the mean and trend removal empties the lowest bins: they take their neighbour's value
    S[:3] = S[3]
    S = np.convolve(np.pad(S, 2, mode="edge"), np.ones(5) / 5, mode="valid")
    return S, len(P)


def median_exp(k):
    """Expected sample median of k unit exponentials (numpy's median: the mean of the two
    central order statistics when k is even; order statistic j has mean sum 1/i, i = k-j+1..k)."""

    def order_mean(j):
        return sum(1.0 / i for i in range(k - j + 1, k + 1))

    if k % 2:
        return order_mean((k + 1) // 2)
    return 0.5 * (order_mean(k // 2) + order_mean(k // 2 + 1))


def acov_from_spectrum(S, n, max_lag=30):
    """Autocovariance (lags 0..n-1) of a spectrum on rfftfreq(m), cut by a Parzen lag window
    at `max_lag` (the Parzen window's spectral window is non-negative, so the result stays a
    valid covariance)."""
    m = 2 * (S.size - 1)
    g = np.fft.irfft(S, m)
    M = min(max_lag, m // 2, n - 1)
    u = np.arange(M + 1) / (M + 1)
    parzen = np.where(u <= 0.5, 1 - 6 * u**2 + 6 * u**3, 2 * (1 - u) ** 3)
    out = np.zeros(n)
    out[: M + 1] = g[: M + 1] * parzen
    return out


def sensor_acov(series, n):
    """The sensor noise's autocovariance (lags 0..n-1) for one channel from the residual
    series of its complete windows (scaled units), or None when it is white: when the
    pooled autocorrelation at lags 1-3 is within 4 / sqrt(samples) of zero (the samples of
    every series together), and the difference-based estimate is kept (it is the more
    robust to low-frequency model error)."""
    S, used = robust_spectrum(series)
    if S is None or used < 3:
        return None
    g = acov_from_spectrum(S, n)
    if g[0] <= 0:
        return None
    total = sum(s.size for s in series)
    if np.all(np.abs(g[1:4] / g[0]) < 4.0 / math.sqrt(total)):
        return None
    return g


def _legendre(t, degree):
    s = 2.0 * (t - t[0]) / max(t[-1] - t[0], 1e-12) - 1.0
    cols, p0, p1 = [], np.ones_like(s), s
    for d in range(1, degree + 1):
        cols.append(p1)
        p0, p1 = p1, ((2 * d + 1) * s * p1 - d * p0) / (d + 1)
    return cols


def _harmonic_cols(t, f, rate, near=(), span=10.0):
    """cos/sin of harmonics of f / 2 up to 4 f, and those within `span` Hz of each of
    `near` (below 0.45 rate)."""
    ks = {k for k in range(1, 9)}
    for fl in near:
        lo, hi = max(1, int((fl - span) / (f / 2))), int((fl + span) / (f / 2)) + 1
        ks |= set(range(lo, hi + 1))
    cols = []
    for k in sorted(ks):
        if k * f / 2 < 0.45 * rate:
            w = 2 * np.pi * k * f / 2 * (t - t[0])
            cols += [np.cos(w), np.sin(w)]
    return cols


def _line_cols(t, fl):
    w = 2 * np.pi * fl * t
    return [np.cos(w), np.sin(w)]


def _fit(t, x, cols):
    X = np.stack([np.ones_like(t), *cols], axis=1)
    coef = lsq(X, x)
    return coef, x - X @ coef


def line_frequencies(rate):
    """Candidate lines: 50 and 60 Hz and their harmonics below 0.45 x the rate."""
    return [k * m for m in MAINS_HZ for k in range(1, 6) if k * m < 0.45 * rate]


def _separable(f, fl, T):
    """A line at fl can be told from the run's harmonics of f / 2 up to 8 f (the response's
    strong ones) when none lies within 2 / T of it."""
    return all(abs(k * f / 2 - fl) > 2.0 / T for k in range(1, 17))


def line_amplitude(t, x, f, fl, rate):
    """Amplitude (m) of a line at fl in x, by least squares weighted with a Hann taper (so
    that no large signal at other frequencies leaks in: a response's transient is not one
    of the run's harmonics) together with the run's harmonics of f / 2 (to 4 f, and near
    fl) and a cubic trend; and its chi2_2 statistic against the local noise level (the
    median periodogram within 10 Hz of fl of what the harmonics to 4 f and the trend leave:
    the median ignores the few lines there), and that level."""
    base = _harmonic_cols(t, f, rate, near=(fl,)) + _legendre(t, DRIFT_DEGREE)
    X = np.stack([np.ones_like(t), *base, *_line_cols(t, fl)], axis=1)
    w = np.hanning(t.size + 2)[1:-1]
    G = np.linalg.inv(X.T @ (X * w[:, None]))
    ab = (G @ (X.T @ (w * x)))[-2:]
    _, res = _fit(t, x, _harmonic_cols(t, f, rate) + _legendre(t, DRIFT_DEGREE))
    rate_t = (t.size - 1) / (t[-1] - t[0])
    s = band_sigma(res, max(fl - _NEAR_HZ, 0.0) / rate_t, (fl + _NEAR_HZ) / rate_t)
    # the weighted estimate's covariance for white noise of the local level s
    C = (G @ (X.T @ (X * (w * w)[:, None])) @ G)[-2:, -2:] * max(s * s, 1e-300)
    return float(math.hypot(*ab)), float(ab @ np.linalg.solve(C, ab)), float(s)


def line_series(t, x, f, fl, rate):
    """The line at fl in x over t (the weighted fit of `line_amplitude`)."""
    base = _harmonic_cols(t, f, rate, near=(fl,)) + _legendre(t, DRIFT_DEGREE)
    X = np.stack([np.ones_like(t), *base, *_line_cols(t, fl)], axis=1)
    w = np.hanning(t.size + 2)[1:-1]
    coef = np.linalg.solve(X.T @ (X * w[:, None]), X.T @ (w * x))
    return X[:, -2:] @ coef[-2:]


def refine_line(runs_t, runs_x, runs_f, fl, rate):
    """The line's frequency within +- LINE_SEARCH_HZ x its order of fl: the peak of the
    summed periodogram (each run's normalised by its median over the search band) of what
    the run's harmonics of f / 2 (to 4 f and near fl) and a cubic trend leave, zero-padded
    16-fold."""
    k = max(1, min(round(fl / m) for m in MAINS_HZ if abs(fl / m - round(fl / m)) < 1e-9))
    half = LINE_SEARCH_HZ * k
    total, grid = None, None
    for t, x, f in zip(runs_t, runs_x, runs_f):
        _, res = _fit(t, x, _harmonic_cols(t, f, rate, near=(fl,)) + _legendre(t, DRIFT_DEGREE))
        n = res.size
        w = np.hanning(n)
        m = 16 * n
        P = np.abs(np.fft.rfft(res * w, m)) ** 2
        fr = np.fft.rfftfreq(m, (t[-1] - t[0]) / (n - 1))
        sel = np.abs(fr - fl) <= half
        if sel.sum() < 3:
            continue
        band = np.linspace(fl - half, fl + half, 201)
        Pi = np.interp(band, fr[sel], P[sel])
        Pi = Pi / max(float(np.median(Pi)), 1e-300)
        total = Pi if total is None else total + Pi
        grid = band
    if total is None:
        return fl
    return float(grid[int(np.argmax(total))])


def find_lines(ds, freqs, *, channels, alpha=0.01):
    """Mains lines in the recorded channels (see the module docstring).

    Arguments:
        ds: the Dataset; freqs: run id -> excitation frequency, Hz.
        channels: the channels searched (the fitted ones and the ram).
        alpha: family-wise level (Bonferroni over channels x candidate lines, and over the
            independent frequencies of each search).

    Returns:
        (entries, corrections): the lines found (dicts for `where`) and, per (run id,
        channel), the series to subtract from the recorded channel.
    """
    entries, corr = [], {}
    rate = float(min(r.sample_rate_hz for r in ds.runs))
    lines = line_frequencies(rate)
    n_tests = max(len(channels) * len(lines), 1)
    for c in channels:
        data = []
        for r in ds.runs:
            ok = np.isfinite(r.channel(c)) if c in r.channels else np.zeros(1, bool)
            if ok.sum() >= 64:
                data.append((r, r.t_s[ok], r.channel(c)[ok], ok))
        for fl0 in lines:
            e = _one_line(data, freqs, fl0, rate, alpha / n_tests, corr, c)
            if e is not None:
                entries.append(e)
    return entries, corr


def _one_line(data, freqs, fl0, rate, level, corr, c):
    """Search, test and (when significant) record the corrections of one candidate line."""
    sep = [d for d in data if _separable(freqs[d[0].id], fl0, d[1][-1] - d[1][0])]
    if not sep:
        return None
    fl = refine_line([d[1] for d in sep], [d[2] for d in sep], [freqs[d[0].id] for d in sep],
                     fl0, rate)
    sep = [d for d in sep if _separable(freqs[d[0].id], fl, d[1][-1] - d[1][0])]
    if not sep:
        return None
    fits = [(d, *line_amplitude(d[1], d[2], freqs[d[0].id], fl, rate)) for d in sep]
    # the frequency was searched: Bonferroni over the independent frequencies there
    n_freq = max(1.0, 2 * LINE_SEARCH_HZ * max(d[1][-1] - d[1][0] for d in sep))
    p = min(1.0, chi2_sf(sum(x[2] for x in fits), 2 * len(fits)) * n_freq)
    # pickup is in every run: at least half of them must show it on their own (p < 0.01),
    # and it must matter: at least MIN_LINE_TO_NOISE of the noise's sd
    amp = float(np.median([x[1] for x in fits]))
    if (
        p > level
        or sum(x[2] > 9.21 for x in fits) < 0.5 * len(fits)
        or amp < MIN_LINE_TO_NOISE * float(np.median([x[3] for x in fits]))
    ):
        return None
    for (r, t, x, ok), *_ in fits:
        full = np.zeros(r.t_s.size)
        full[ok] = line_series(t, x, freqs[r.id], fl, rate)
        corr[r.id, c] = corr.get((r.id, c), 0.0) + full
    return {
        "kind": "artefact",
        "what": "mains pickup",
        "frequency_hz": round(fl, 3),
        "channel": c,
        "amplitude_m": amp,
        "runs": [x[0][0].id for x in fits],
        "p_value": p,
    }


def _long_run_factor(series, lags=20):
    """1 + 2 sum of the (Bartlett-weighted) autocorrelations of the pooled series: how much
    correlated residuals inflate the variance of a slope fitted through them."""
    num, den = np.zeros(lags + 1), 0.0
    for x in series:
        x = x - x.mean()
        den += float(x @ x)
        for k in range(1, min(lags, x.size - 1) + 1):
            num[k] += float(x[k:] @ x[:-k])
    if den <= 0:
        return 1.0
    rho = num[1:] / den
    w = 1.0 - np.arange(1, lags + 1) / (lags + 1)
    return float(max(1.0 + 2.0 * np.sum(w * rho), 1.0))


def residual_drift(W, model_ch, run_spans, *, sigma_m, alpha=0.01, offsets=False,
                   offsets_only=()):
    """Slow drift (and, with `offsets`, a sensor's offset): per run and channel, a quadratic
    in absolute time (and a constant) through the baseline's residual on all the run's
    windows (a drift or an offset in the data is the negative of one in the residual; what
    the model reproduces, a slow physical motion or the mean shift of a nonlinear response,
    is not in the residual; each window's mean and slope both inform it), tested together
    against their covariance (from the residual's long-run variance: correlated residuals
    count for less) at `alpha` / (runs x channels), and kept only when they move the
    channel by more than its sensor noise over the run. A slope only (and a constant), with
    a single window. Without `offsets` the run's mean is kept.

    A recorder's zero is set at the rig's static rest; drift since then leaves every later
    run with an offset as well as a slope, and the offset matters as much: the model is
    started from each window's measured positions and returns to the rig's rest, so an
    offset left in reads as a transient and a mismatch in every window. Offsets are looked
    for only in a record that drifts (the caller's choice, from `find_drift`): at a
    baseline with model error the windows' mean residual is partly that error.

    Arguments:
        W: the WindowSet; model_ch: channel -> (K, n) model traces.
        run_spans: run id -> (t_first, t_last) of the run's record, s.
        sigma_m: channel -> the sensor noise sd, m.
        offsets: fit each run-channel's constant too.
        offsets_only: (run id, channel) pairs whose drift was already taken from the record
            (`find_drift`): with `offsets`, only their constant is fitted here. The windows
            are short (a few periods), so a slope and a curve through them would also take
            part of a misfit at the drive's frequency, which a biased parameter leaves
            there, and make the biased fit look right.

    Returns:
        (entries, corrections): as `find_lines`; a correction is (coefficients of 1, s and
        s^2 - 1/3 with s = (t - mid) / half-span, the mid-time, the half-span).
    """
    entries, corr = [], {}
    n_tests = max(len(W.run_ids) * len(W.channels), 1)
    grid = np.linspace(-1.0, 1.0, 101)
    for ri, rid in enumerate(W.run_ids):
        t0, t1 = run_spans[rid]
        tm, half = 0.5 * (t0 + t1), max(0.5 * (t1 - t0), 1e-9)
        sel = np.flatnonzero(W.run == ri)
        for ci, c in enumerate(W.channels):
            deg = 0 if offsets and (rid, c) in offsets_only else (2 if sel.size >= 2 else 1)
            tt, pieces = [], []
            for k in sel:
                m = W.mask[k, ci] > 0
                if m.sum() >= 8:
                    tt.append(W.t[k][m])
                    pieces.append(model_ch[c][k][m] - W.target[k, ci][m])
            if not tt:
                continue
            s = (np.concatenate(tt) - tm) / half
            r = np.concatenate(pieces)
            X = np.stack([np.ones_like(s), s, s * s - 1.0 / 3.0][: deg + 1], axis=1)
            coef = lsq(X, r)
            res = r - X @ coef
            var = float(res @ res) / max(r.size - deg - 1, 1) * _long_run_factor(pieces)
            lo = 0 if offsets else 1  # the coefficients tested and removed
            C = np.linalg.inv(X.T @ X)[lo:, lo:] * var
            stat = float(coef[lo:] @ np.linalg.solve(C, coef[lo:]))
            p = chi2_sf(stat, deg + 1 - lo)
            b = -coef  # in the data
            if not offsets:
                b[0] = 0.0
            slow = np.stack([grid, grid * grid - 1.0 / 3.0][:deg], axis=1) @ b[1:] if deg else 0.0
            size = float(np.ptp(slow))  # the drift over the run
            if p > alpha / n_tests or max(size, abs(b[0])) <= sigma_m.get(c, 0.0):
                continue
            corr[rid, c] = (b, tm, half)
            entries.append({
                "kind": "artefact",
                "what": "drift",
                "frequency_hz": None,
                "channel": c,
                "run": rid,
                "amplitude_m": size,
                "offset_m": float(b[0]),
                "rate_m_s": float(b[1] / half) if deg else 0.0,
                "p_value": p,
                "seen_in": "residual",
            })
    return entries, corr


def drift_series(ds, corr):
    """The drift corrections of `residual_drift` as series on each run's samples."""
    out = {}
    for (rid, c), (b, tm, half) in corr.items():
        s = (ds.run(rid).t_s - tm) / half
        out[rid, c] = np.stack([np.ones_like(s), s, s * s - 1.0 / 3.0][: b.size], axis=1) @ b
    return out


def clean_dataset(ds, corrections):
    """The dataset with each (run id, channel) correction subtracted from its channel."""
    if not corrections:
        return ds
    runs = []
    for r in ds.runs:
        ch = dict(r.channels)
        for (rid, c), v in corrections.items():
            if rid == r.id:
                ch[c] = ch[c] - v
        runs.append(dataclasses.replace(r, channels=ch))
    return dataclasses.replace(ds, runs=tuple(runs))


DRIFT_BAND_HZ = 0.25  # drift: what varies no faster than this (and a quarter of the drive)
DRIFT_MAX_DEGREE = 10
_DRIFT_HARMONICS = 16  # harmonics of f / 2 (to 8 f) fitted with the drift


def drift_degree(span_s, f):
    """Legendre degree of the drift basis over `span_s` seconds of a run driven at f Hz: a
    trend (degree 1) plus a wander up to f_c = min(DRIFT_BAND_HZ, f / 4) (a degree-d
    polynomial swings through about d / 2 cycles: 2 span f_c more), at most
    DRIFT_MAX_DEGREE; 0 (no estimate) when 2 span f_c is under 1: over so short a record a
    slow drift cannot be told from the rig's own settling, which the fit's windows model."""
    n = 2.0 * span_s * min(DRIFT_BAND_HZ, f / 4.0)
    return 0 if n < 1.0 else int(min(math.ceil(n) + 1, DRIFT_MAX_DEGREE))


def _legendre_on(s, degree):
    """Legendre polynomials 1..degree at s in [-1, 1] (columns)."""
    cols, p0, p1 = [], np.ones_like(s), s
    for d in range(1, degree + 1):
        cols.append(p1)
        p0, p1 = p1, ((2 * d + 1) * s * p1 - d * p0) / (d + 1)
    return np.stack(cols, axis=1)


def record_drift(t, x, f, rate, *, span, skip_s):
    """Slow drift in one recorded channel, without the model: after the start (`skip_s`),
    least squares of the run's harmonics of f / 2 (to 8 f, below 0.45 x rate: a steady
    sine-driven rig repeats at f, or at f / 2 when it halves) together with Legendre
    polynomials over the run's span (degree `drift_degree`), so that what the rig does at
    the drive's harmonics cannot enter the drift, and what repeats is never called drift.

    Arguments:
        t, x: the channel's finite samples (s, m); f: the drive, Hz; rate: samples/s.
        span: (t_first, t_last) of the run's record (the polynomials' domain).

    Returns:
        (b, stat, dof, size, sigma): the drift's Legendre coefficients (degree 1..d; their
        mean over the run is 0), its chi2_d statistic against the coefficients' covariance
        (the residual's long-run variance: correlated noise counts for less), d, the drift's
        peak-to-peak after the start, and the residual's passband noise sd; None when the
        record after the start is too short (under 2 drive periods or 64 samples, or too
        short for a drift: `drift_degree` 0).
    """
    t0, t1 = span
    keep = t >= t0 + skip_s
    t, x = t[keep], x[keep]
    if t.size < 64 or (t[-1] - t[0]) * f < 2.0:
        return None
    tm, half = 0.5 * (t0 + t1), max(0.5 * (t1 - t0), 1e-9)
    deg = drift_degree(t[-1] - t[0], f)
    if deg == 0:
        return None
    cols = []
    for k in range(1, _DRIFT_HARMONICS + 1):
        if k * f / 2 < 0.45 * rate:
            w = 2 * np.pi * k * f / 2 * (t - t[0])
            cols += [np.cos(w), np.sin(w)]
    P = _legendre_on((t - tm) / half, deg)
    X = np.column_stack([np.ones_like(t), *cols, P])
    coef = lsq(X, x)
    res = x - X @ coef
    b = coef[-deg:]
    dof = max(t.size - X.shape[1], 1)
    var = float(res @ res) / dof * _long_run_factor([res])
    try:
        C = np.linalg.inv(X.T @ X)[-deg:, -deg:] * var
        stat = float(b @ np.linalg.solve(C, b))
    except np.linalg.LinAlgError:
        return None
    grid = np.linspace((t[0] - tm) / half, (t[-1] - tm) / half, 201)
    size = float(np.ptp(_legendre_on(grid, deg) @ b))
    sigma = band_sigma(res, PASSBAND_DRIFT[0], PASSBAND_DRIFT[1])
    return b, stat, deg, size, sigma


PASSBAND_DRIFT = (0.03, 0.12)  # x rate: the noise sd read below any anti-alias filter


def find_drift(ds, freqs, *, channels, skip_s, alpha=0.01):
    """Slow drift in the recorded channels (`record_drift` per run and channel), kept when its
    coefficients are significant at `alpha` / (runs x channels) and it moves the channel by
    more than its noise sd over the run.

    Returns:
        (entries, corrections, examined): as `find_lines`; a correction is the drift's
        series on the run's samples (its polynomial, of zero mean over the run's span, after
        the start skip; held at its first value over the start); examined: the (run id,
        channel) pairs whose record was long enough to be looked at.
    """
    entries, corr, examined = [], {}, set()
    n_tests = max(len(ds.runs) * len(channels), 1)
    for r in ds.runs:
        span = (float(r.t_s[0]), float(r.t_s[-1]))
        tm, half = 0.5 * (span[0] + span[1]), max(0.5 * (span[1] - span[0]), 1e-9)
        for c in channels:
            if c not in r.channels:
                continue
            x = r.channel(c)
            ok = np.isfinite(x)
            got = record_drift(r.t_s[ok], x[ok], freqs[r.id], r.sample_rate_hz, span=span,
                               skip_s=skip_s)
            if got is None:
                continue
            examined.add((r.id, c))
            b, stat, deg, size, sigma = got
            p = chi2_sf(stat, deg)
            if p > alpha / n_tests or not size > sigma:
                continue
            # over the start (not fitted) the drift is held at its first fitted value
            s = (np.maximum(r.t_s, r.t_s[ok][r.t_s[ok] >= span[0] + skip_s][0]) - tm) / half
            P = _legendre_on(s, deg)
            corr[r.id, c] = P @ b
            entries.append({
                "kind": "artefact",
                "what": "drift",
                "frequency_hz": None,
                "channel": c,
                "run": r.id,
                "amplitude_m": size,
                "rate_m_s": float((P[-1] @ b - P[0] @ b) / (2.0 * half)),
                "p_value": p,
                "seen_in": "record",
            })
    return entries, corr, examined
