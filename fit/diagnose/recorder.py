"""The recorder's anti-alias filter, seen in the ram channel's noise (docs/diagnose.md,
"The noise model").

Every channel of one recorder goes through the same anti-alias filter, so its sensor noise
is coloured: flat up to the filter's corner, falling off above it, with the A/D converter's
quantisation (white, LSB^2 / 12) underneath. A noise model that assumes white noise then
takes the filter's colour for model error (a null sweep recorded through a filter at a fifth
of the rate fails every noise test), and one that estimates the colour from the response
residual takes model error for noise (model error of a sine-driven rig is smooth, so it
looks like a low-pass too, and a planted effect then hides under a raised noise floor).

The ram record tells the two apart: the ram is the input, so what its periodic smoother
leaves is the ram sensor's noise alone, whatever the rig does. `detect`:

- per run whose ram was smoothed as periodic, the Hann periodogram of the raw ram (mains
  lines already removed) less its smoothed ram; their median over runs at each frequency
  (so a bin a run's smoother could not fit leaves no trace), divided by ln 2 (the median of
  exponential variables; `fit.diagnose.noise.median_exp` for a few runs), is the ram noise's
  spectrum;
- its level in the passband, the median of every run's periodogram values over 0.03-0.12 x
  the rate (below any anti-alias filter's corner, at a fifth of the rate or higher), over
  ln 2, is the ram sensor's noise variance
  (the filter's tail, which the difference-based estimate sees, is not);
- the spectrum over that level is the filter's power response G(f), smoothed over 0.02 x
  the rate;
  a filter is **detected** when G's median over the top of the band (0.36-0.5 x the rate)
  is below `DROP` (0.5: 3 dB). White noise gives 1 there to within a few per cent.

`channel_spectrum` then gives each response channel's sensor-noise spectrum from its
residual's windows, using bins where model error is rare: its level is the median of every
(window, bin) periodogram value over G(f), over the bins from 0.14 x the rate up to where G
has fallen to a half for the last time (the excitation's harmonics and the start transients
of one run take a
few of those values, not the median); below the top of that band the spectrum is the level
times G, above it the channel's own median periodogram (the filter's tail and the channel's
quantisation floor, where no model error reaches).

The same filter also acts on what the rig does itself. The model is driven by the recorded
(filtered) ram, so for a linear rig model and data see the filter alike; but the harmonics a
nonlinear rig makes itself (stops, friction: 4-6 x 15 Hz sit near an 83 Hz corner) reach
the data through the filter and the model without it. `fit_shape` fits the filter's power
response to G, the Butterworth family A / (1 + (f / f_c)^(2 N)) (real order N) over a white
floor, and `FilterShape` takes the minimum-phase response of that magnitude (the classic
analog anti-alias filters, Butterworth, Bessel, Chebyshev, elliptic, are minimum-phase:
their phase follows from their magnitude; a linear-phase digital decimation filter is
not). `through_recorder` then puts the model where the rig is: where a run's ram is smoothed
as periodic, the filter is taken out of it (`unfiltered_ram`: harmonic k f_b of the
smoothed ram divided by H(k f_b)), the model is driven by that, and its response channels
are seen through the whole filter (`correction(whole=True)`), which holds for any rig,
linear or not. Where the ram is not periodic, the model keeps the recorded ram and its
responses are seen through C(f) = H(f) / |H(f_0)| e^(i 2 pi f tau_0), tau_0 = -arg H(f_0) /
(2 pi f_0) the filter's phase delay at the run's excitation f_0, which the recorded ram, and
so the model, already carries (for the fundamental C = 1; the harmonics k f_0 of a
sine-driven rig get the filter's gain and the phase by which it departs from a delay; the
ram's own harmonics get the filter twice).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .._ram import FILTER_DROP as DROP
from .._ram import PASSBAND
from .noise import median_exp

TOP = (0.36, 0.5)  # x rate: where a filter shows
LEVEL_FROM = 0.14  # x rate: a response channel's level from here up to G = 1/2
_LN2 = math.log(2.0)


@dataclasses.dataclass(frozen=True)
class RecorderFilter:
    """The ram channel's noise spectrum over its passband level (G, on `freq`, fractions of
    the rate), that level as an sd (m), G's median over the top of the band, and whether
    that is a filter."""

    freq: np.ndarray
    gain2: np.ndarray
    passband_sigma_m: float
    top_gain2: float
    detected: bool
    shape: FilterShape | None = None  # the fitted power response (detected filters only)

    def at(self, f_rel) -> np.ndarray:
        """G at frequencies given as fractions of the rate."""
        return np.interp(f_rel, self.freq, self.gain2)

    def half_power(self) -> float:
        """The highest frequency (x rate) where G is still a half or more."""
        up = np.flatnonzero(self.gain2 >= 0.5)
        return float(self.freq[up[-1]]) if up.size else float(PASSBAND[1])

    def summary(self) -> dict:
        return {
            "detected": self.detected,
            "top_gain2": self.top_gain2,
            "half_power_rate_fraction": self.half_power(),
            "ram_passband_sigma_m": self.passband_sigma_m,
            "fitted_shape": self.shape.summary() if self.shape is not None else None,
        }


def _periodogram(x):
    w = np.hanning(x.size)
    return np.abs(np.fft.rfft(x * w)) ** 2 / float(np.sum(w * w))


def detect_in(ds, *window_sets) -> RecorderFilter | None:
    """`detect` on the recorded ram of every run in the window sets (None entries skipped),
    with the ram fits the windows were cut with."""
    return detect([
        (ds.run(rid).channel("ram_m"), rf)
        for W in window_sets if W is not None for rid, rf in zip(W.run_ids, W.ram_fits)
    ])  # fmt: skip


def detect(records) -> RecorderFilter | None:
    """The recorder filter from the ram record (see the module docstring), or None when no
    run's ram was smoothed as periodic (nothing then separates the ram's noise from it).

    Arguments:
        records: per run, (the recorded ram on the run's samples, m, mains lines removed;
            the run's `fit._ram.RamFit`).
    """
    spectra, n_min = [], None
    for x, rf in records:
        x = np.asarray(x, dtype=float)
        if rf.method != "periodic" or x.size != rf.t.size or not np.all(np.isfinite(x)):
            continue
        spectra.append((np.fft.rfftfreq(x.size), _periodogram(x - rf.smoothed)))
        n_min = x.size if n_min is None else min(n_min, x.size)
    if not spectra:
        return None
    # runs of different lengths: each on the grid of the shortest
    grid = np.fft.rfftfreq(n_min)
    P = np.asarray([np.interp(grid, fr, s) for fr, s in spectra])
    S = np.median(P, axis=0) / median_exp(len(P)) if len(P) > 2 else np.mean(P, axis=0)
    pb = (grid >= PASSBAND[0]) & (grid <= PASSBAND[1])
    level = float(np.median(P[:, pb])) / _LN2  # every (run, bin) value there
    if not level > 0:
        return None
    # smoothed over 0.02 x the rate (the filter's shape varies on that scale and more)
    h = max(2, int(0.01 / max(grid[1], 1e-12)))
    G = np.convolve(np.pad(S / level, h, mode="edge"), np.ones(2 * h + 1) / (2 * h + 1),
                    mode="valid")
    top = float(np.median(G[(grid >= TOP[0]) & (grid <= TOP[1])]))
    detected = bool(top < DROP)
    shape = fit_shape(grid, G) if detected else None
    return RecorderFilter(grid, G, math.sqrt(level), top, detected, shape)


def channel_spectrum(series, filt: RecorderFilter) -> np.ndarray | None:
    """One response channel's sensor-noise spectrum on rfftfreq(n) (n the series' common
    length; white noise of variance s^2 -> s^2) from its residual series (mean and trend
    removed here), or None with fewer than 3 series (see the module docstring)."""
    P = []
    for x in series:
        s = np.arange(x.size) - (x.size - 1) / 2
        r = x - x.mean() - s * (np.dot(s, x) / np.dot(s, s))
        P.append(_periodogram(r))
    if len(P) < 3:
        return None
    P = np.asarray(P)
    f = np.fft.rfftfreq(series[0].size)
    G = np.maximum(filt.at(f), 1e-6)
    hi = filt.half_power()
    band = (f >= LEVEL_FROM) & (f <= hi)
    if band.sum() < 2:  # a filter with its corner low in the band: the last bins above half
        band = (f > PASSBAND[1]) & (G >= 0.5) & (f <= hi)
    if band.sum() < 1:
        return None
    level = float(np.median(P[:, band] / G[band])) / _LN2
    own = np.median(P, axis=0) / median_exp(len(P))
    own = np.convolve(np.pad(own, 2, mode="edge"), np.ones(5) / 5, mode="valid")
    return np.where(f <= hi, level * G, own)



ORDERS = np.arange(1.0, 12.001, 0.25)  # the Butterworth family's orders tried
CORNERS = np.exp(np.linspace(math.log(0.03), math.log(0.5), 281))  # x rate, 1 % apart
_MP_POINTS = 1 << 15  # the minimum-phase grid: 0 .. _MP_SPAN x the corner
_MP_SPAN = 64.0


@dataclasses.dataclass(frozen=True)
class FilterShape:
    """A recorder filter's power response fitted to G: level / (1 + (f / corner)^(2 order))
    + floor (frequencies as fractions of the rate; the floor is the white quantisation and
    tail under the filter, not part of it), and its minimum-phase response."""

    corner: float
    order: float
    level: float
    floor: float
    _phase: tuple = dataclasses.field(default=(), repr=False, compare=False)

    def gain2(self, f_rel) -> np.ndarray:
        """The filter's power response |H|^2 (1 in the passband; no floor)."""
        return 1.0 / (1.0 + (np.abs(np.asarray(f_rel, dtype=float)) / self.corner)
                      ** (2 * self.order))

    def response(self, f_rel) -> np.ndarray:
        """H at frequencies given as fractions of the rate (f >= 0): the minimum-phase
        response of `gain2`, by the folded real cepstrum of ln |H| on 0 .. 64 corners."""
        fg, ph = self._phase or _min_phase(self.corner, self.order)
        f = np.abs(np.asarray(f_rel, dtype=float))
        return np.sqrt(self.gain2(f)) * np.exp(1j * np.interp(f, fg, ph))

    def summary(self) -> dict:
        return {"corner_rate_fraction": self.corner, "order": self.order,
                "floor": self.floor}


def _min_phase(corner, order):
    """The minimum phase of `gain2` on 0 .. `_MP_SPAN` corners. The folded cepstrum of ln |H|
    on a grid cut at F corners is off by a pure delay proportional to 1 / F (the magnitude
    beyond F left out); two grids, F and 2 F, extrapolated (Richardson), leave 1e-3 rad
    against the Butterworth's closed form, where one left 0.2-0.6 rad at half the rate."""
    fg, ph = _cepstral_phase(corner, order, _MP_SPAN, _MP_POINTS)
    f2, ph2 = _cepstral_phase(corner, order, 2 * _MP_SPAN, 2 * _MP_POINTS)
    return fg, 2.0 * np.interp(fg, f2, ph2) - ph


def _cepstral_phase(corner, order, span, points):
    fg = np.linspace(0.0, span * corner, points // 2 + 1)
    c = np.fft.irfft(-0.5 * np.log1p((fg / corner) ** (2 * order)), points)
    w = np.zeros(points)
    w[0], w[1 : points // 2], w[points // 2] = 1.0, 2.0, 1.0
    return fg, np.unwrap(np.angle(np.exp(np.fft.rfft(c * w))))


def fit_shape(freq, G, lo=PASSBAND[0]) -> FilterShape | None:
    """`FilterShape` by least squares in relative terms over `lo` .. 0.5 x the rate: on a
    grid of corners (1 % apart) and orders (quarter steps), level and floor by weighted
    linear least squares (G ~ level B + floor, residual (model - G) / G), then once again
    without the bins off by more than 4 robust sd (a mains line's leftover, a smoother's
    miss). None when nothing fits with a positive level."""
    freq, G = np.asarray(freq, float), np.asarray(G, float)
    sel = (freq >= lo) & (freq <= 0.5) & (G > 0)
    f, g = freq[sel], G[sel]
    if f.size < 8:
        return None
    keep, ref = np.ones(f.size, bool), g  # residuals relative to G first, then to the fit
    best = None
    for _ in range(3):
        w = keep.astype(float)
        X2 = 1.0 / ref
        s22, t2 = np.sum(w * X2 * X2), np.sum(w * X2 * g / ref)
        best = (math.inf,)
        for order in ORDERS:  # every corner at once
            X1 = 1.0 / (1.0 + (f[None, :] / CORNERS[:, None]) ** (2 * order)) / ref
            # normal equations of min sum w (a X1 + b X2 - G / ref)^2
            s11, s12 = np.sum(w * X1 * X1, -1), np.sum(w * X1 * X2, -1)
            t1 = np.sum(w * X1 * g / ref, -1)
            det = s11 * s22 - s12 * s12
            a = (t1 * s22 - t2 * s12) / det
            b = (s11 * t2 - s12 * t1) / det
            # a floor cannot be negative: there, the level alone
            a, b = np.where(b < 0, t1 / s11, a), np.maximum(b, 0.0)
            cost = np.sum(w * (a[:, None] * X1 + b[:, None] * X2 - g / ref) ** 2, -1)
            cost = np.where(a > 0, cost, np.inf)
            i = int(np.argmin(cost))
            if cost[i] < best[0]:
                best = (float(cost[i]), float(CORNERS[i]), float(order), float(a[i]),
                        float(b[i]), (a[i] * X1[i] + b[i] * X2) * ref)
        if not math.isfinite(best[0]):
            return None
        fitted = best[5]
        r = g / fitted - 1.0
        mad = 1.4826 * np.median(np.abs(r - np.median(r)))
        keep, ref = np.abs(r) <= 4 * max(mad, 1e-12), fitted
    _, corner, order, level, floor, _ = best
    return FilterShape(corner, order, level, floor, _min_phase(corner, order))


def correction(shape: FilterShape, n: int, f0_rel: float, *, whole: bool = False) -> np.ndarray:
    """The (n, n) map that shows n samples of a model response channel as the recorder
    does: C(f) = H(f) / |H(f0)| e^(i 2 pi f tau0), tau0 = -arg H(f0) / (2 pi f0) (see the
    module docstring), or with `whole` H(f) itself (for a model driven by the ram with the
    filter taken out, `unfiltered_ram`), applied by FFT to the window extended on both sides
    (`_extension`) and cut back to the window."""
    pad = n - 1
    m = n + 2 * pad
    f = np.fft.rfftfreq(m)
    if whole:
        C = shape.response(f)
    else:
        h0 = shape.response(np.array([f0_rel]))[0]
        C = shape.response(f) * np.exp(2j * np.pi * f * phase_delay(shape, f0_rel)) / abs(h0)
    ext = _extension(n, pad, f0_rel)  # (m, n)
    y = np.fft.irfft(np.fft.rfft(ext, axis=0) * C[:, None], m, axis=0)
    return np.ascontiguousarray(y[pad : pad + n])


def phase_delay(shape: FilterShape, f0_rel: float) -> float:
    """The filter's phase delay at f0 (both in units of the sample rate): -arg H(f0) / (2 pi
    f0), in samples."""
    return -float(np.angle(shape.response(np.array([f0_rel]))[0])) / (2 * np.pi * f0_rel)


INVERT_FROM = 0.25  # |H|^2: harmonics of the ram where the filter keeps less are left as they are


def unfiltered_ram(rf, shape: FilterShape):
    """The run's smoothed ram with the recorder's filter taken out (`fit._ram.RamFit`), or
    None when its smoother is not periodic. The recorded ram is the drive seen through the
    filter: its harmonic k f_b, divided by H(k f_b), is the drive itself (where |H|^2 >=
    `INVERT_FROM`; above, at the noise level of any smooth ram, it is left as it is)."""
    if rf.method != "periodic" or rf.coef is None or rf.harmonics < 1:
        return None
    if rf.unfilter is not None:  # already taken out
        return rf
    dt = float(np.median(np.diff(rf.t)))
    H = shape.response(np.arange(1, rf.harmonics + 1) * rf.base_hz * dt)
    keep = np.abs(H) ** 2 >= INVERT_FROM
    return rf.unfiltered(np.where(keep, 1.0 / np.where(keep, H, 1.0), 1.0))


def _extension(n, pad, f0_rel):
    """(n + 2 pad, n): the window continued `pad` samples on each side, as a linear map of
    its samples: a least-squares fit of a line and the harmonics of f0 / 2 or f0 (up to 0.4 x
    the rate, at most n / 4 columns), continued, plus what it leaves reflected oddly about each
    end (x[-j] = 2 x[0] - x[j]: continuous there). A filter's memory reaches before the
    window's start; a sine-driven response continues as its harmonics do, where a bare
    reflection would reverse it."""
    s = np.arange(-pad, n + pad, dtype=float)
    # the base: f0 / 2, else f0, with at least 1.5 cycles in the window (closer harmonics
    # are nearly collinear over it and continue wildly); none for slower runs
    base = next((b for b in (0.5 * f0_rel, f0_rel) if b * n >= 1.5), None)
    h = np.arange(1, int(0.4 / base) + 1) if base else np.arange(0)
    h = h[: max(0, (n // 4 - 2) // 2)]
    w = 2 * np.pi * (base or 0.0) * h
    X = np.column_stack([np.ones_like(s), s / n, *np.cos(np.outer(s, w)).T,
                         *np.sin(np.outer(s, w)).T])
    inside = slice(pad, pad + n)
    if np.linalg.cond(X[inside]) > 1e8:  # a window too short for its harmonics: the line
        X = X[:, :2]
    P = X @ np.linalg.pinv(X[inside], rcond=1e-10)  # (m, n): the fit, everywhere
    eye = np.eye(n)
    R = eye - P[inside]  # what the fit leaves, on the window
    left = 2 * R[:1] - R[pad:0:-1]
    right = 2 * R[-1:] - R[-2 : -pad - 2 : -1]
    return np.concatenate([P[:pad] + left, eye, P[pad + n :] + right])


def through_recorder(W, filt: RecorderFilter | None, freqs: dict):
    """The window set seen through the recorder filter, or W as it is when no filter was
    detected. Per run whose ram is smoothed as periodic, the model is driven by the ram with
    the filter taken out (`unfiltered_ram`), its start positions are the records' one phase
    delay of the fundamental later (what the filter showed then), and its response channels
    are seen through the whole filter (`correction(whole=True)`); other runs keep the
    recorded ram and see the filter less the fundamental's delay (`correction`).
    `WindowSet.response_filter` holds each window's map."""
    if W is None or filt is None or not filt.detected or filt.shape is None:
        return W
    if W.response_filter is not None:  # already seen through it
        return W
    n = W.t.shape[1]
    dt = float(np.median(np.diff(W.t[0])))
    ram = W.ram.copy()
    ram_rate = None if W.ram_rate is None else W.ram_rate.copy()
    pos0, fits, maps = W.pos0.copy(), list(W.ram_fits), []
    cols = [W.channels.index(c) if c in W.channels else None for c in ("frame_m", "head_rel_m")]
    for ri, rid in enumerate(W.run_ids):
        f0 = freqs[rid] * dt
        rf = unfiltered_ram(fits[ri], filt.shape) if fits and ram_rate is not None else None
        maps.append(correction(filt.shape, n, f0, whole=rf is not None))
        if rf is None:
            continue
        fits[ri] = rf
        tau0 = phase_delay(filt.shape, f0)  # samples
        for k in np.flatnonzero(W.run == ri):
            ram[k], ram_rate[k] = rf.at(W.t[k])
            for j, c in enumerate(cols):
                if c is not None and np.all(W.mask[k, c, : int(tau0) + 3] > 0):
                    pos0[k, j] = np.interp(tau0, np.arange(n), W.target[k, c])
    return dataclasses.replace(W, ram=ram, ram_rate=ram_rate, pos0=pos0, ram_fits=tuple(fits),
                               response_filter=np.stack([maps[r] for r in W.run]))
