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
        }


def _periodogram(x):
    w = np.hanning(x.size)
    return np.abs(np.fft.rfft(x * w)) ** 2 / float(np.sum(w * w))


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
    return RecorderFilter(grid, G, math.sqrt(level), top, bool(top < DROP))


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

