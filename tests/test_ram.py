"""fit._ram: the recorded ram smoothed before it drives the model (errors in variables)."""

import math

import numpy as np
import pytest

from fit._ram import fit_ram, local_smooth

RATE = 250.0
SIGMA = 1.0e-5


def _periodic(t, f=8.07):
    w = 2 * np.pi * f * t
    return 1.5e-3 * (np.sin(w) + 0.05 * np.sin(2 * w + 1.0) + 0.03 * np.sin(3 * w + 2.0))


def test_periodic_ram_error_matches_the_projection_closed_form():
    """A least-squares projection onto p columns leaves noise of variance sigma^2 p / n per
    sample on average; the chosen model is periodic, its frequency found off the hint."""
    t = np.arange(1126) / RATE
    x = _periodic(t)
    rng = np.random.default_rng(0)
    errs, fits = [], []
    for _ in range(8):
        r = fit_ram(t, x + rng.normal(0, SIGMA, t.size), 8.0)
        fits.append(r)
        errs.append(np.mean((r.smoothed - x) ** 2))
    assert all(r.method == "periodic" for r in fits)
    assert all(abs(r.frequency_hz - 8.07) < 2e-3 for r in fits)
    assert np.mean([r.sigma_m for r in fits]) == pytest.approx(SIGMA, rel=0.1)
    p = np.mean([3 + 2 * r.harmonics for r in fits])
    closed = SIGMA * math.sqrt(p / t.size)
    assert math.sqrt(np.mean(errs)) == pytest.approx(closed, rel=0.3)
    # and far below the recorded ram's own noise
    assert math.sqrt(np.mean(errs)) < 0.25 * SIGMA


def test_chirp_falls_back_to_the_local_smoother_and_its_error_estimate():
    """A chirp is no periodic signal: the local smoother is chosen, and its stated error
    (sigma sqrt(tr S / n)) holds to 30 %."""
    t = np.arange(1126) / RATE
    x = 1.5e-3 * np.sin(2 * np.pi * (3 * t + 1.0 * t**2))
    rng = np.random.default_rng(1)
    r = fit_ram(t, x + rng.normal(0, SIGMA, t.size), 3.0)
    assert r.method == "local"
    rms = math.sqrt(np.mean((r.smoothed - x) ** 2))
    assert rms < 0.8 * SIGMA
    assert rms == pytest.approx(r.error_sd_m, rel=0.3)


def test_local_smoother_is_exact_on_cubics_and_linear():
    t = np.linspace(-1, 1, 200)
    x = 0.3 - t + 2 * t**2 - 0.5 * t**3
    assert np.allclose(local_smooth(x, 21), x, atol=1e-12)
    a, b = np.sin(7 * t), np.cos(3 * t)
    assert np.allclose(local_smooth(a + 2 * b, 11), local_smooth(a, 11) + 2 * local_smooth(b, 11))


def test_apply_is_the_same_linear_smoother():
    t = np.arange(800) / RATE
    rng = np.random.default_rng(2)
    r = fit_ram(t, _periodic(t, 5.3) + rng.normal(0, SIGMA, t.size), 5.0)
    e = rng.normal(0, SIGMA, t.size)
    assert np.allclose(r.apply(_periodic(t, 5.3) + rng.normal(0, SIGMA, t.size) * 0 + e)
                       - r.apply(e), r.apply(_periodic(t, 5.3)), atol=1e-12)
    # a noise draw through the smoother keeps about p / n of its power
    assert np.std(r.apply(e)) < 0.3 * SIGMA


def test_none_mode_and_missing_samples():
    t = np.arange(600) / RATE
    x = _periodic(t)
    x[100:110] = np.nan
    r = fit_ram(t, x, 8.0, mode="none")
    assert r.method == "none" and np.all(np.isfinite(r.smoothed))
    r = fit_ram(t, x, 8.0)
    assert r.method == "periodic" and np.all(np.isfinite(r.smoothed))
    assert np.max(np.abs(r.smoothed[100:110] - _periodic(t)[100:110])) < 1e-6


def test_a_record_with_dropped_samples_keeps_its_frequency_and_the_periodic_smoother():
    """A second of samples missing from a 4.5 s run: the FFT took the samples as evenly
    spaced, found 6.04 Hz for 8.07 Hz and chose the local smoother, whose linear
    interpolation across the gap then drove the model."""
    t = np.arange(1126) / RATE
    keep = (t < 1.2) | (t > 2.2)
    t = t[keep]
    x = _periodic(t)
    r = fit_ram(t, x + np.random.default_rng(3).normal(0, SIGMA, t.size), 8.0)
    assert r.method == "periodic"
    assert abs(r.frequency_hz - 8.07) < 2e-3
    assert math.sqrt(np.mean((r.smoothed - x) ** 2)) < 0.5 * SIGMA


def test_the_local_smoother_does_not_reach_across_a_gap():
    """Each stretch between gaps is smoothed on its own: a jump across the gap leaves both
    sides as they are (a cubic on either side is kept exactly)."""
    from fit._ram import _local_smooth_segments

    t = np.concatenate([np.arange(100), 150 + np.arange(100)]) / RATE
    x = np.where(t < 0.5, 1e-3 * t**2, 2e-3 - 1e-3 * t)
    assert np.allclose(_local_smooth_segments(t, x, 21), x, atol=1e-15)
    assert not np.allclose(local_smooth(x, 21), x, atol=1e-9)
