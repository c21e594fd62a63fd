"""The recorded ram as a noisy measurement of the drive (errors in variables).

The model is driven by the ram trace. Driven by the *recorded* trace, the ram sensor's noise
enters the model's input, and a least-squares fit then biases the parameters towards those
that damp the noise's response (5-7 standard errors on K_h for a null dataset with 10 um of
ram noise, `benchmarks/README_diagnose.md`). So each run's ram is smoothed before it drives
the model, by one of two linear smoothers chosen per run by Stein's unbiased risk estimate
(SURE) with the ram sensor's noise sigma:

- **periodic**: a constant, a quadratic trend and the harmonics of f_b (f_b the run's
  fundamental f, or f / 2 for a period-doubled ram), fitted by least squares over the whole
  run; f is estimated (the spectrum's peak near the nominal frequency, refined by minimising
  the fit's residual), and the number of harmonics is chosen by BIC. A smoothed sample's
  error sd is sigma sqrt(p / n) on average (p columns, n samples): for 4.5 s at 250 Hz and
  10 harmonics, 0.14 sigma.
- **local**: a local cubic (Savitzky-Golay) over an odd window of L samples, L chosen by
  SURE, for rams that are not periodic (a chirp, a multi-sine, a distorted or modulated
  run); error sd sigma sqrt(h_0) (h_0 the filter's central weight).

SURE = |x - S x|^2 - n sigma^2 + 2 sigma^2 tr(S) estimates |S x_true - x_true|^2 + sigma^2 tr(S
S^T)-ish (the smoothing's bias plus its noise), so a periodic model that does not fit the ram
loses to the local one by its residual. The smoothing is linear in the data (for the chosen
structure), so the noise it leaves is the smoother applied to the sensor noise: `RamFit.apply`
lets the noise model push exactly that through the rig (`fit.diagnose.noise_model.noise_model`).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

MODES = ("auto", "periodic", "local", "none")
# a step of t_s longer than this many times the median step is a gap in the record (samples
# the recorder dropped), not timestamp jitter
GAP_STEPS = 2.5
_LOCAL_ORDER = 3
_LOCAL_WINDOWS = (5, 7, 9, 11, 15, 21, 29, 41, 57, 81)


def time_gaps(t: np.ndarray) -> np.ndarray:
    """Indices k where t[k + 1] - t[k] is a gap: more than GAP_STEPS median steps."""
    dt = np.diff(np.asarray(t, dtype=float))
    if dt.size == 0:
        return np.zeros(0, dtype=int)
    return np.flatnonzero(dt > GAP_STEPS * float(np.median(dt)))


def _mean_rate(t: np.ndarray) -> float:
    """Samples per second: (n - 1) / duration, or 1 / the median step where the record has
    gaps (which would make the former too low)."""
    if time_gaps(t).size:
        return 1.0 / float(np.median(np.diff(t)))
    return (t.size - 1) / (t[-1] - t[0])


def _local_smooth_segments(t: np.ndarray, x: np.ndarray, L: int) -> np.ndarray:
    """`local_smooth` within each stretch of the record between gaps (so that no local fit
    reaches across samples the recorder dropped); on a record without gaps, exactly it."""
    cuts = time_gaps(t) + 1
    if not cuts.size:
        return local_smooth(x, L)
    return np.concatenate([local_smooth(seg, L) for seg in np.split(np.asarray(x, float), cuts)])


def noise_sigma(x: np.ndarray, order: int = 3) -> float:
    """Difference-based noise estimate of a sampled series (Hall et al. 1990 style): the
    order-d difference of white noise has variance C(2d, d) sigma^2, while a smooth signal's
    shrinks like (w dt)^(2d)."""
    x = np.asarray(x, dtype=float)
    if x.size <= order + 2:
        return float("nan")
    d = np.diff(x, n=order)
    return float(np.sqrt(np.mean(d * d) / math.comb(2 * order, order)))


@dataclasses.dataclass(frozen=True)
class RamFit:
    """One run's smoothed ram and the smoother that made it.

    method: "periodic", "local" or "none"; t: the run's sample times, s; smoothed: the
    smoothed ram on t, m; sigma_m: the ram sensor's noise estimate, m; frequency_hz: the
    estimated fundamental (periodic); base_hz, harmonics: the periodic model's base and
    count; window: the local smoother's length, samples; error_sd_m: RMS error of a
    smoothed sample due to the noise, m; risk: SURE of each structure tried (m^2).
    """

    method: str
    t: np.ndarray
    smoothed: np.ndarray
    sigma_m: float
    frequency_hz: float | None = None
    base_hz: float | None = None
    harmonics: int = 0
    window: int = 0
    error_sd_m: float = 0.0
    risk: dict = dataclasses.field(default_factory=dict)
    coef: np.ndarray | None = None  # periodic: the model's coefficients
    # periodic: complex factors applied to harmonics 1..harmonics after the least-squares fit
    # (a recorder filter taken out of the ram, `fit.diagnose.recorder.unfiltered_ram`)
    unfilter: np.ndarray | None = None

    def apply(self, x: np.ndarray) -> np.ndarray:
        """The same linear smoother applied to another series on `t` (e.g. a noise draw)."""
        x = np.asarray(x, dtype=float)
        if self.method == "periodic":
            X = _design(self.t, self.base_hz, self.harmonics)
            coef = lsq(X, x)
            if self.unfilter is not None:
                coef = scale_harmonics(coef, self.unfilter)
            return X @ coef
        if self.method == "local":
            return _local_smooth_segments(self.t, x, self.window)
        return x

    def unfiltered(self, factors: np.ndarray) -> RamFit:
        """A periodic fit with its harmonics scaled by `factors` (complex, one per harmonic),
        here and in `apply`: the drive before a filter whose response is 1 / factors."""
        coef = scale_harmonics(self.coef, factors)
        X = _design(self.t, self.base_hz, self.harmonics)
        return dataclasses.replace(self, coef=coef, smoothed=X @ coef,
                                   unfilter=np.asarray(factors, dtype=complex))

    def at(self, tw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The smoothed ram and its rate at times tw (within the run): the periodic model
        evaluated exactly; else the smoothed samples interpolated, and their central
        differences."""
        if self.method == "periodic":
            span, c = (self.t[0], self.t[-1]), self.coef
            return (_design(tw, self.base_hz, self.harmonics, span) @ c,
                    _design(tw, self.base_hz, self.harmonics, span, rate=True) @ c)
        v = np.interp(tw, self.t, self.smoothed)
        return v, np.interp(tw, self.t, np.gradient(self.smoothed, self.t))

    def summary(self) -> dict:
        return {
            "method": self.method,
            "sigma_m": self.sigma_m,
            "frequency_hz": self.frequency_hz,
            "base_hz": self.base_hz,
            "harmonics": self.harmonics,
            "window_samples": self.window,
            "error_sd_m": self.error_sd_m,
        }


def scale_harmonics(coef, factors) -> np.ndarray:
    """Periodic coefficients (`_design`'s columns) with harmonic k's complex amplitude
    a_k - i b_k (of a_k cos + b_k sin) multiplied by factors[k - 1]."""
    c = np.array(coef, dtype=float)
    z = (c[3::2] - 1j * c[4::2]) * np.asarray(factors)
    c[3::2], c[4::2] = z.real, -z.imag
    return c


def lsq(X, y):
    """Least-squares coefficients by the normal equations (the columns here, a trend and
    harmonics over many periods, are well conditioned; numpy's SVD-based lstsq is 10-50x
    slower on small problems), falling back to lstsq when they are not."""
    G = X.T @ X
    try:
        L = np.linalg.cholesky(G + 1e-14 * np.trace(G) / G.shape[0] * np.eye(G.shape[0]))
    except np.linalg.LinAlgError:
        return np.linalg.lstsq(X, y, rcond=None)[0]
    return np.linalg.solve(L.T, np.linalg.solve(L, X.T @ y))


def _design(t, base_hz, harmonics, span=None, rate=False):
    """Columns: 1, a quadratic trend (Legendre over `span` = (t0, t1), default t's own),
    cos/sin of k base_hz (t - t0); with `rate`, their time derivatives instead."""
    t0, t1 = span if span is not None else (t[0], t[-1])
    g = 2.0 / max(t1 - t0, 1e-12)
    s = g * (t - t0) - 1.0
    if rate:
        cols = [np.zeros_like(t), np.full_like(t, g), 3.0 * s * g]
    else:
        cols = [np.ones_like(t), s, 1.5 * s * s - 0.5]
    for k in range(1, harmonics + 1):
        om = 2 * np.pi * k * base_hz
        w = om * (t - t0)
        cols += [-om * np.sin(w), om * np.cos(w)] if rate else [np.cos(w), np.sin(w)]
    return np.stack(cols, axis=1)


def peak_frequency(t, x, hint_hz):
    """The spectrum's peak within 30 % of `hint_hz` (parabolic interpolation, zero-padded);
    a record with gaps is first read onto a uniform grid at its median step (the FFT takes
    its samples as evenly spaced)."""
    if time_gaps(t).size:
        rate = _mean_rate(t)
        grid = t[0] + np.arange(int((t[-1] - t[0]) * rate) + 1) / rate
        t, x = grid, np.interp(grid, t, x)
    rate = (t.size - 1) / (t[-1] - t[0])
    y = (x - x.mean()) * np.hanning(x.size)
    n = 8 * x.size
    X = np.abs(np.fft.rfft(y, n))
    f = np.fft.rfftfreq(n, 1.0 / rate)
    sel = (f > 0.7 * hint_hz) & (f < 1.3 * hint_hz)
    if not sel.any():
        return float(hint_hz)
    i = int(np.flatnonzero(sel)[np.argmax(X[sel])])
    if 0 < i < X.size - 1:
        a, b, c = np.log(X[i - 1 : i + 2] + 1e-300)
        den = a - 2 * b + c
        return float(f[i] + (0.5 * (a - c) / den if den != 0 else 0.0) * (f[1] - f[0]))
    return float(f[i])


def _rss(t, x, base_hz, harmonics):
    X = _design(t, base_hz, harmonics)
    r = x - X @ lsq(X, x)
    return float(r @ r)


def refine_frequency(t, x, hint_hz, harmonics=5) -> float:
    """The fundamental minimising the residual of a periodic fit (golden section over one
    spectral resolution either side of the spectrum's peak)."""
    f0 = peak_frequency(t, x, hint_hz)
    span = 1.0 / max(t[-1] - t[0], 1e-6)
    nyq = 0.45 * _mean_rate(t)
    h = max(1, min(harmonics, int(nyq / f0)))
    a, b = f0 - span, f0 + span
    g = (math.sqrt(5) - 1) / 2
    c, d = b - g * (b - a), a + g * (b - a)
    fc, fd = _rss(t, x, c, h), _rss(t, x, d, h)
    for _ in range(40):
        if fc < fd:
            b, d, fd = d, c, fc
            c = b - g * (b - a)
            fc = _rss(t, x, c, h)
        else:
            a, c, fc = c, d, fd
            d = a + g * (b - a)
            fd = _rss(t, x, d, h)
    return 0.5 * (a + b)


def _sg_weights(L, order=_LOCAL_ORDER):
    """Savitzky-Golay weights: row i gives the fit of L samples evaluated at sample i."""
    j = np.arange(L) - (L - 1) / 2
    V = np.vander(j / max((L - 1) / 2, 1), order + 1, increasing=True)
    return V @ np.linalg.pinv(V)  # (L, L) hat matrix


def local_smooth(x: np.ndarray, L: int, order: int = _LOCAL_ORDER) -> np.ndarray:
    """Local polynomial (Savitzky-Golay) smoothing over L samples; the first and last L // 2
    samples from the fit of the first / last L samples (a linear smoother throughout)."""
    x = np.asarray(x, dtype=float)
    if L <= order + 1 or x.size < L:
        return x.copy()
    H = _sg_weights(L, order)
    h = L // 2
    y = np.convolve(x, H[h][::-1], mode="same")
    y[:h] = H[:h] @ x[:L]
    y[-h:] = H[-h:] @ x[-L:]
    return y


def _local_trace(n, L, order=_LOCAL_ORDER):
    H = _sg_weights(L, order)
    h = L // 2
    return float((n - 2 * h) * H[h, h] + np.trace(H[:h, :h]) + np.trace(H[-h:, -h:]))


def fit_ram(t, x, hint_hz: float, *, mode: str = "auto", order: int = 3) -> RamFit:
    """Smooth one run's recorded ram (see the module docstring).

    Arguments:
        t, x: the run's sample times (s) and ram (m; NaN where missing).
        hint_hz: the run's nominal (or stated actual) excitation frequency.
        mode: "auto" (the lower SURE of the two smoothers), "periodic", "local", "none".
        order: difference order of the noise estimator.
    """
    t = np.asarray(t, dtype=float)
    x = np.asarray(x, dtype=float)
    ok = np.isfinite(x)
    if ok.sum() < 16 or mode == "none":
        xs = np.interp(t, t[ok], x[ok]) if ok.any() else np.zeros_like(t)
        return RamFit("none", t, xs, noise_sigma(x[ok], order) if ok.sum() > 8 else 0.0)
    tt, xx = t[ok], x[ok]
    n = xx.size
    rate = _mean_rate(tt)
    f = refine_frequency(tt, xx, hint_hz)
    sigma = _ram_sigma(t, x, ok, f, rate, order)
    s2 = sigma * sigma
    risk, best = {}, None
    if mode in ("auto", "periodic"):
        for base in (f, f / 2):
            hm = _max_harmonics(base, rate, n)
            Q, _ = np.linalg.qr(_design(t, base, hm)[ok])
            rss = float(xx @ xx) - np.cumsum((Q.T @ xx) ** 2)  # RSS of the first p columns
            # the count by BIC (a harmonic must carry more than ~sqrt(2 ln n / n) sigma);
            # SURE's own minimum over many nested models overfits noise now and then
            ps = 3 + 2 * np.arange(1, hm + 1)
            h = 1 + int(np.argmin(rss[ps - 1] + math.log(n) * s2 * ps))
            key = ("periodic", base, h)
            risk[key] = float(rss[2 + 2 * h]) - n * s2 + 2 * s2 * (3 + 2 * h)
            if best is None or risk[key] < risk[best]:
                best = key
    if mode in ("auto", "local"):
        xi = np.interp(t, tt, xx)
        for L in _LOCAL_WINDOWS:
            if L > n // 4:
                break
            r = (xi - _local_smooth_segments(t, xi, L))[ok]
            key = ("local", None, L)
            risk[key] = float(r @ r) - n * s2 + 2 * s2 * _local_trace(n, L)
            if best is None or risk[key] < risk[best]:
                best = key
    kind, base, k = best
    names = {f"{a}:{'' if b is None else round(b, 4)}:{c}": v for (a, b, c), v in risk.items()}
    if kind == "periodic":
        X = _design(t, base, k)
        coef = lsq(X[ok], xx)
        err = sigma * math.sqrt((3 + 2 * k) / n)
        return RamFit("periodic", t, X @ coef, sigma, f, base, k, 0, err, names, coef)
    xs = _local_smooth_segments(t, np.interp(t, tt, xx), k)
    err = sigma * math.sqrt(_local_trace(n, k) / n)
    return RamFit("local", t, xs, sigma, f, None, 0, k, err, names)


_MAX_HARMONICS = 100
PASSBAND = (0.03, 0.12)  # x rate: below any anti-alias filter's corner (a fifth or higher)
FILTER_DROP = 0.5  # noise power at the top of the band below this share of it: a filter


def _max_harmonics(base, rate, n):
    return max(1, min(int(0.45 * rate / base), (n // 4 - 3) // 2, _MAX_HARMONICS))


def _ram_sigma(t, x, ok, f, rate, order):
    """The ram sensor's noise: the smaller of two estimates robust to the signal: the
    difference estimator on what the richest periodic model leaves (right for a periodic
    ram, however distorted), and the median of the periodogram over the top of the band,
    0.3-0.5 x the rate (right for any ram whose content lies lower: a chirp, a multi-sine).
    Both see the top of the band, where a recorder's anti-alias filter has taken most of
    the noise away; when what the periodic model leaves shows one (see below), its level
    in the passband instead (`fit._recorder`)."""
    X = _design(t, f / 2, _max_harmonics(f / 2, rate, int(ok.sum())))[ok]
    xx = x[ok]
    res = xx - X @ lsq(X, xx)
    a = noise_sigma(res, order)
    top = band_sigma(np.interp(t, t[ok], xx), 0.3, 0.5)
    # a recorder's anti-alias filter: what the periodic model leaves is flat through the
    # passband (0.03-0.18 x rate) and far below that at the top of the band, which both
    # estimates above then see; the noise that reaches the model is the passband's
    # passband (the harmonics of f / 2 up to 4 f fitted: the richest model's many columns
    # would take noise out of most bins there)
    Xl = _design(t, f / 2, 8)[ok]
    low = np.interp(t, t[ok], xx - Xl @ lsq(Xl, xx))
    pb, mid = band_sigma(low, *PASSBAND), band_sigma(low, 0.13, 0.18)
    if top * top < FILTER_DROP * pb * pb and mid * mid > FILTER_DROP * pb * pb:
        return float(pb)
    return float(min(a, top))


def band_sigma(x, lo, hi):
    """sigma of white noise from the median of the Hann-tapered periodogram over the band
    [lo, hi] (fractions of the sampling rate): the median of exponential variables is ln 2
    times their mean, and the median ignores the few bins a line falls on."""
    x = np.asarray(x, dtype=float) - np.mean(x)
    w = np.hanning(x.size)
    P = np.abs(np.fft.rfft(x * w)) ** 2 / float(np.sum(w * w))
    fr = np.fft.rfftfreq(x.size)
    sel = (fr >= lo) & (fr <= hi)
    if sel.sum() < 5:
        return float("inf")
    return float(math.sqrt(np.median(P[sel]) / math.log(2.0)))
