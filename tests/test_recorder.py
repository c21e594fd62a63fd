"""fit._recorder: the recorder's anti-alias filter seen in the ram's noise, and the response
channels' sensor-noise spectrum coloured by it."""

import numpy as np
import pytest
from scipy import signal

from fit._ram import fit_ram
from fit.diagnose import recorder as R

RATE = 250.0


def _noise(rng, size, fc_fraction, sigma=1.0):
    """White noise of sd sigma (its density at RATE), through a 4th-order Butterworth
    anti-alias filter at fc_fraction x the rate (None: none), simulated 8 x faster."""
    if fc_fraction is None:
        return rng.normal(0.0, sigma, size)
    x = rng.normal(0.0, sigma * np.sqrt(8.0), 8 * size)
    b, a = signal.butter(4, 2 * fc_fraction / 8)
    return signal.lfilter(b, a, x)[::8]


def _ram_records(rng, fc_fraction, n_runs=5, duration=4.5, sigma=1e-5):
    t = np.arange(int(duration * RATE) + 1) / RATE
    out = []
    for i in range(n_runs):
        f = 3.0 + 3.3 * i
        x = 1.5e-3 * np.sin(2 * np.pi * f * t) + 6e-5 * np.sin(4 * np.pi * f * t + 1)
        x = x + _noise(rng, t.size, fc_fraction, sigma)
        out.append((x, fit_ram(t, x, f, mode="periodic")))
    return out


@pytest.mark.parametrize("fc", [0.2, 0.25, 0.33])
def test_filter_detected_and_ram_level(fc):
    filt = R.detect(_ram_records(np.random.default_rng(3), fc))
    assert filt.detected
    # the ram sensor's sigma where the rig responds: its passband level, 10 um
    assert filt.passband_sigma_m == pytest.approx(1e-5, rel=0.1)
    assert fc - 0.05 < filt.half_power() < fc + 0.05


def test_white_ram_noise_is_no_filter():
    filt = R.detect(_ram_records(np.random.default_rng(4), None))
    assert not filt.detected
    assert filt.top_gain2 == pytest.approx(1.0, abs=0.15)
    assert filt.passband_sigma_m == pytest.approx(1e-5, rel=0.1)


def test_channel_level_ignores_low_frequency_model_error():
    """A response channel's noise (15 um through the same filter) under a smooth error at a
    run's harmonics (two windows in each of 7 runs): its variance recovered within 15 %,
    although the error carries 4 times the noise's power."""
    rng = np.random.default_rng(5)
    filt = R.detect(_ram_records(rng, 0.2))
    n, series, truth = 126, [], []
    t = np.arange(n) / RATE
    for i in range(7):
        f = 3.0 + 2.5 * i
        for _ in range(2):
            e = _noise(rng, n, 0.2, 1.5e-5)
            truth.append(e)
            err = 6e-5 * np.sin(2 * np.pi * f * t + i) + 2e-5 * np.sin(4 * np.pi * f * t)
            series.append(e + err)
    S = R.channel_spectrum(series, filt)
    var_true = float(np.mean(np.concatenate(truth) ** 2))
    var_model = float(np.fft.irfft(S, n)[0])
    assert var_model == pytest.approx(var_true, rel=0.15)
    # the difference of the error's power from the noise's: 4 x
    assert np.mean(np.concatenate(series) ** 2) > 3 * var_true


@pytest.mark.parametrize("fc", [None, 0.2])
def test_ram_sigma_is_the_passband_level(fc):
    """The ram smoother's noise sigma behind an anti-alias filter is the noise that reaches
    the model (the passband's, 10 um), not the filter's tail (1-2 um), so the periodic
    smoother is chosen as for white noise."""
    rng = np.random.default_rng(6)
    t = np.arange(1126) / RATE
    for f in (3.0, 8.1, 15.4):
        x = 1.5e-3 * np.sin(2 * np.pi * f * t) + 6e-5 * np.cos(4 * np.pi * f * t)
        rf = fit_ram(t, x + _noise(rng, t.size, fc, 1e-5), f)
        assert rf.method == "periodic"
        assert rf.sigma_m == pytest.approx(1e-5, rel=0.15)
