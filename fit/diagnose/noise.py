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
- `clean_dataset`: a dataset with such corrections subtracted.

Drift and the sensors' offsets are `fit.diagnose.drift`.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .._ram import band_sigma, lsq
from .._stats import chi2_sf
from .._threads import thread_map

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


def _legendre(t, degree, span=None):
    """Legendre polynomials 1..degree (columns) over t, mapped to [-1, 1] by `span`
    (t_first, t_last), by default t's own."""
    t0, t1 = span if span is not None else (t[0], t[-1])
    s = 2.0 * (t - t0) / max(t1 - t0, 1e-12) - 1.0
    cols, p0, p1 = [], np.ones_like(s), s
    for d in range(1, degree + 1):
        cols.append(p1)
        p0, p1 = p1, ((2 * d + 1) * s * p1 - d * p0) / (d + 1)
    return cols


def _harmonic_cols(t, f, rate, near=(), span=10.0, top=8, cache=None, drop=frozenset()):
    """cos/sin of harmonics of f / 2 up to `top` (8: 4 f), and those within `span` Hz of
    each of `near` (below 0.45 rate), less the orders in `drop`; `cache` (a dict kept for
    one t and f) keeps the columns already computed."""
    ks = set(range(1, top + 1))
    for fl in near:
        lo, hi = max(1, int((fl - span) / (f / 2))), int((fl + span) / (f / 2)) + 1
        ks |= set(range(lo, hi + 1))
    ks -= set(drop)
    cache = {} if cache is None else cache
    cols = []
    for k in sorted(ks):
        if k * f / 2 < 0.45 * rate:
            pair = cache.get(k)
            if pair is None:
                pair = _harmonic(t, f, k, cache)
                cache[k] = pair
            cols += pair
    return cols


_EXACT_EVERY = 8  # `_harmonic`: cos / sin evaluated directly at every 8th order


def _harmonic(t, f, k, cache):
    """cos / sin of harmonic k of f / 2: from harmonic k - 1 by angle addition when the
    cache holds it (a few multiplications per sample where a direct order costs two
    transcendental calls), directly at k = 1 and every `_EXACT_EVERY`-th order so the
    rounding cannot build up: as close to cos / sin of k w in extended precision as
    np.cos(k * w) itself (4.6e-13 at k w = 6 300 rad, where rounding k w costs that
    much)."""
    prev, one = cache.get(k - 1), cache.get(1)
    if prev is None or one is None or k % _EXACT_EVERY == 0:
        w = 2 * np.pi * k * f / 2 * (t - t[0])
        return np.cos(w), np.sin(w)
    (c, s), (c1, s1) = prev, one
    return c * c1 - s * s1, s * c1 + c * s1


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
    """A line at fl can be told from the run's harmonics of f / 2 when none of the strong
    ones (up to 8 f) lies within 2 / T of it, and none of the others within `_NEAR_HZ` (the
    line regression's columns) within 1 / T, the record's resolution: a coincident one
    would take the line (a 4 Hz run's 25th harmonic of f / 2 is 50 Hz)."""
    return not _near_harmonics(f, fl, T)


def _near_harmonics(f, fl, T):
    """The orders k of the harmonics of f / 2 too near a line at fl to tell it from them
    (`_separable`): the strong ones (k <= 16) within 2 / T, the others within 1 / T."""
    top = max(16, int((fl + _NEAR_HZ) / (f / 2)) + 1)
    return [k for k in range(1, top + 1) if abs(k * f / 2 - fl) <= (2.0 if k <= 16 else 1.0) / T]


def line_amplitude(t, x, f, fl, rate, cache=None):
    """Amplitude (m) of a line at fl in x, by least squares weighted with a Hann taper (so
    that no large signal at other frequencies leaks in: a response's transient is not one
    of the run's harmonics) together with the run's harmonics of f / 2 (to 4 f, and near
    fl) and a cubic trend; and its chi2_2 statistic against the local noise level (the
    median periodogram within 10 Hz of fl of what the harmonics to 4 f and the trend leave:
    the median ignores the few lines there), and that level. `cache`: a dict kept for one
    (t, f, x), as in `_harmonic_cols`."""
    cache = {} if cache is None else cache
    base = _harmonic_cols(t, f, rate, near=(fl,), cache=cache) + _legendre(t, DRIFT_DEGREE)
    X = np.stack([np.ones_like(t), *base, *_line_cols(t, fl)], axis=1)
    w = np.hanning(t.size + 2)[1:-1]
    G = np.linalg.inv(X.T @ (X * w[:, None]))
    ab = (G @ (X.T @ (w * x)))[-2:]
    res = cache.get("residual")
    if res is None:  # what the harmonics and the trend leave does not depend on fl
        _, res = _fit(t, x, _harmonic_cols(t, f, rate, cache=cache) + _legendre(t, DRIFT_DEGREE))
        cache["residual"] = res
    rate_t = (t.size - 1) / (t[-1] - t[0])
    s = band_sigma(res, max(fl - _NEAR_HZ, 0.0) / rate_t, (fl + _NEAR_HZ) / rate_t)
    # the weighted estimate's covariance for white noise of the local level s
    C = (G @ (X.T @ (X * (w * w)[:, None])) @ G)[-2:, -2:] * max(s * s, 1e-300)
    return float(math.hypot(*ab)), float(ab @ np.linalg.solve(C, ab)), float(s)


def line_series(t, x, f, fl, rate, drop=frozenset()):
    """The line at fl in x over t (the weighted fit of `line_amplitude`); `drop`: orders of
    the harmonics of f / 2 left out of the regression (they and the line are then one)."""
    base = _harmonic_cols(t, f, rate, near=(fl,), drop=drop) + _legendre(t, DRIFT_DEGREE)
    X = np.stack([np.ones_like(t), *base, *_line_cols(t, fl)], axis=1)
    w = np.hanning(t.size + 2)[1:-1]
    coef = np.linalg.solve(X.T @ (X * w[:, None]), X.T @ (w * x))
    return X[:, -2:] @ coef[-2:]


def refine_line(runs_t, runs_x, runs_f, fl, rate, caches=None):
    """The line's frequency within +- LINE_SEARCH_HZ x its order of fl: the peak of the
    summed periodogram (each run's normalised by its median over the search band) of what
    the run's harmonics of f / 2 (to 4 f and near fl) and a cubic trend leave, zero-padded
    16-fold; `caches`: one `_harmonic_cols` cache per run."""
    caches = caches or [None] * len(runs_t)
    k = max(1, min(round(fl / m) for m in MAINS_HZ if abs(fl / m - round(fl / m)) < 1e-9))
    half = LINE_SEARCH_HZ * k
    total, grid = None, None
    for t, x, f, cache in zip(runs_t, runs_x, runs_f, caches):
        cols = _harmonic_cols(t, f, rate, near=(fl,), cache=cache)
        _, res = _fit(t, x, cols + _legendre(t, DRIFT_DEGREE))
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
    rate = float(min(r.sample_rate_hz for r in ds.runs))
    lines = line_frequencies(rate)
    n_tests = max(len(channels) * len(lines), 1)

    def channel(c):  # the channels are independent: a thread each (numpy's LAPACK and FFT
        # calls release the GIL, so they share the cores)
        data, found, corr = [], [], {}
        for r in ds.runs:
            ok = np.isfinite(r.channel(c)) if c in r.channels else np.zeros(1, bool)
            if ok.sum() >= 64:  # the last: columns and residuals kept across the lines
                data.append((r, r.t_s[ok], r.channel(c)[ok], ok, {}))
        for fl0 in lines:
            e = _one_line(data, freqs, fl0, rate, alpha / n_tests, corr, c)
            if e is not None:
                found.append(e)
        return found, corr

    entries, corr = [], {}
    for found, cc in thread_map(channel, list(channels)):
        entries += found
        corr.update(cc)
    return entries, corr


SUBHARMONIC_P = 1e-3  # the odd harmonics of f / 2 to 7 f / 2 jointly significant: period doubling


def _subharmonic(t, x, f, rate) -> bool:
    """Whether the series carries the odd harmonics of f / 2 (f / 2 to 7 f / 2) beside f's
    (to 4 f) and a cubic trend: a chi2_8 test of their least-squares fit at SUBHARMONIC_P,
    with the noise level from what the fit leaves."""
    trend = _legendre(t, DRIFT_DEGREE)
    even = _harmonic_cols(t, 2 * f, rate, top=4) + trend  # f to 4 f
    both = _harmonic_cols(t, f, rate, top=8) + trend  # f / 2 to 4 f
    _, r0 = _fit(t, x, even)
    _, r1 = _fit(t, x, both)
    s2 = float(r1 @ r1) / max(t.size - 1 - len(both), 1)
    n_odd = len(both) - len(even)
    return chi2_sf((float(r0 @ r0) - float(r1 @ r1)) / max(s2, 1e-300), n_odd) < SUBHARMONIC_P


def _line_base(d, f, fl, rate):
    """The frequency whose halves are the run's harmonics in a line's regression, with the
    columns' cache: f (harmonics of f / 2, a period-doubled response allowed) when the line
    is separable from those; else 2 f (harmonics of f only) when it is separable from them
    and the run's channel shows no odd harmonic of f / 2 (an 8 Hz run's 15th harmonic of
    4 Hz is 60 Hz, but a run that does not period-double has nothing there); else None."""
    T = d[1][-1] - d[1][0]
    if _separable(f, fl, T):
        return f, d[4]
    if _separable(2 * f, fl, T) and not _subharmonic(d[1], d[2], f, rate):
        return 2 * f, d[4].setdefault("base f", {})
    return None


def _one_line(data, freqs, fl0, rate, level, corr, c):
    """Search, test and (when significant) record the corrections of one candidate line."""
    based = [(d, _line_base(d, freqs[d[0].id], fl0, rate)) for d in data]
    sep = [(d, *b) for d, b in based if b is not None]
    if not sep:
        return None
    fl = refine_line([d[1] for d, *_ in sep], [d[2] for d, *_ in sep], [b for _, b, _ in sep],
                     fl0, rate, caches=[cc for *_, cc in sep])
    sep = [(d, b, cc) for d, b, cc in sep if _separable(b, fl, d[1][-1] - d[1][0])]
    if not sep:
        return None
    # per run: (data, base, amplitude, chi2_2, local noise sd)
    fits = [(d, b, *line_amplitude(d[1], d[2], b, fl, rate, cc)) for d, b, cc in sep]
    # the frequency was searched: Bonferroni over the independent frequencies there
    n_freq = max(1.0, 2 * LINE_SEARCH_HZ * max(d[1][-1] - d[1][0] for d, *_ in sep))
    p = min(1.0, chi2_sf(sum(x[3] for x in fits), 2 * len(fits)) * n_freq)
    # pickup is in every run: at least half of them must show it on their own (p < 0.01),
    # and it must matter: at least MIN_LINE_TO_NOISE of the noise's sd
    amp = float(np.median([x[2] for x in fits]))
    if (
        p > level
        or sum(x[3] > 9.21 for x in fits) < 0.5 * len(fits)
        or amp < MIN_LINE_TO_NOISE * float(np.median([x[4] for x in fits]))
    ):
        return None
    for (r, t, x, ok, _c), b, *_ in fits:
        full = np.zeros(r.t_s.size)
        full[ok] = line_series(t, x, b, fl, rate)
        corr[r.id, c] = corr.get((r.id, c), 0.0) + full
    # pickup is in every run: where the line falls on one of a run's weak harmonics only
    # (above 8 f, which the rig barely drives: a 3.13 Hz run's 16th is 50.07 Hz), the line
    # and those harmonics are removed together; left in, the pickup failed that run's noise
    # tests (rigsim's artefact-0, seed offset 18000: a false alarm)
    taken = {d[0].id for d, *_ in fits}
    merged = []
    for r, t, x, ok, _c in data:
        near = _near_harmonics(freqs[r.id], fl, t[-1] - t[0])
        if r.id in taken or not near or min(near) <= 16:
            continue
        full = np.zeros(r.t_s.size)
        full[ok] = line_series(t, x, freqs[r.id], fl, rate, drop=frozenset(near))
        corr[r.id, c] = corr.get((r.id, c), 0.0) + full
        merged.append(r.id)
    return {
        "kind": "artefact",
        "what": "mains pickup",
        "frequency_hz": round(fl, 3),
        "channel": c,
        "amplitude_m": amp,
        "runs": [d[0].id for d, *_ in fits] + merged,
        "with_harmonic_runs": merged,
        "p_value": p,
    }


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
