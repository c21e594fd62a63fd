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


# the model's responses seen through the recorder's filter (`FilterShape`, `correction`)


def _analog_butterworth(f_rel, corner, order):
    """The analog Butterworth low-pass's response (closed form, its poles) at f (x rate)."""
    k = np.arange(order)
    poles = np.exp(1j * np.pi * (2 * k + order + 1) / (2 * order))  # on the unit circle
    s = 1j * np.asarray(f_rel, dtype=float)[:, None] / corner
    return np.prod(-poles / (s - poles), axis=1)


@pytest.mark.parametrize(
    "corner, order, floor", [(0.2, 4, 3e-4), (0.166, 4, 0.07), (0.33, 4, 0.0), (0.25, 2, 1e-3),
                             (0.17, 6, 0.01)])  # fmt: skip
def test_filter_shape_recovered_from_a_noisy_power_response(corner, order, floor):
    """The fitted Butterworth family recovers a known power response (level 0.95, a white
    floor under it) from values with 10 % multiplicative noise, smoothed over 0.02 x the
    rate as `detect` smooths G, and a mains line's leftover spike."""
    rng = np.random.default_rng(11)
    f = np.fft.rfftfreq(2251)
    G = 0.95 / (1 + (f / corner) ** (2 * order)) + floor
    noisy = G * np.exp(rng.normal(0.0, 0.1 * np.sqrt(45), f.size))
    noisy = np.convolve(np.pad(noisy, 22, mode="edge"), np.ones(45) / 45, mode="valid")
    noisy[np.abs(f - 0.12) < 0.003] *= 3.0
    sh = R.fit_shape(f, noisy)
    assert sh.corner == pytest.approx(corner, rel=0.03)
    assert sh.order == pytest.approx(order, abs=0.5)
    band = (f > 0.03) & (f < 0.5)
    assert np.max(np.abs(sh.gain2(f[band]) - G[band] / 0.95 + floor / 0.95)) < 0.03


@pytest.mark.parametrize("f0_hz", [8.0, 13.0, 15.5, 18.0])
def test_correction_of_a_sine_driven_response_against_the_closed_form(f0_hz):
    """A response with harmonics k f0 (k = 1..6) seen through a 4th-order Butterworth at
    83 Hz, recorded at 500 Hz, the fundamental's phase delay taken off (the ram carries it):
    harmonic k becomes |C_k| cos(... + arg C_k), C_k = H(k f0) / |H(f0)| e^(i k phi(f0)) ...
    with H the analog filter in closed form. Over the whole 0.5 s window, edges included,
    the map's error is under 5 % of the change it must make (at 18 Hz the 4th harmonic
    loses 13 % and turns by 20 degrees); a constant and a ramp pass unchanged."""
    rate, n, corner = 500.0, 250, 83.0 / 500.0
    sh = R.FilterShape(corner, 4.0, 1.0, 0.0, R._min_phase(corner, 4.0))
    f0 = f0_hz / rate
    F = R.correction(sh, n, f0)
    s = np.arange(n)
    k = np.arange(1, 7)
    amp = np.array([1.0, 0.3, 0.2, 0.1, 0.06, 0.04])
    ph = np.random.default_rng(2).uniform(-np.pi, np.pi, k.size)
    H = _analog_butterworth(k * f0, corner, 4)
    C = H / np.abs(H[0]) * np.exp(-1j * k * np.angle(H[0]))
    x = sum(a * np.cos(2 * np.pi * kk * f0 * s + p) for a, kk, p in zip(amp, k, ph))
    want = sum(a * abs(c) * np.cos(2 * np.pi * kk * f0 * s + p + np.angle(c))
               for a, kk, p, c in zip(amp, k, ph, C))  # fmt: skip
    err = np.sqrt(np.mean((F @ x - want) ** 2))
    change = np.sqrt(np.mean((x - want) ** 2))
    assert change > 1e-3  # the filter matters at these harmonics
    assert err < 0.05 * change
    np.testing.assert_allclose(F @ np.ones(n), 1.0, atol=1e-5)
    np.testing.assert_allclose(F @ (s / n), s / n, atol=1e-4)


def test_minimum_phase_is_the_butterworth_phase():
    """Off a pure delay (which the correction takes off with the fundamental's), the
    response's phase is the analog Butterworth's to 1 degree up to twice its corner."""
    corner = 0.2
    sh = R.FilterShape(corner, 4.0, 1.0, 0.0, R._min_phase(corner, 4.0))
    f = np.linspace(0.005, 0.4, 80)
    got, want = np.unwrap(np.angle(sh.response(f))), np.unwrap(np.angle(_analog_butterworth(
        f, corner, 4)))
    d = got - want
    d -= f * np.dot(f, d) / np.dot(f, f)  # a delay: a line through the origin
    assert np.max(np.abs(np.degrees(d))) < 1.0
    np.testing.assert_allclose(np.abs(sh.response(f)) ** 2, 1 / (1 + (f / corner) ** 8),
                               rtol=1e-12)


def test_windows_carry_the_correction_into_the_model_channels(tiny):
    """`through_recorder` gives every window its run's map (the whole filter where the ram
    is smoothed as periodic, which then drives the model with the filter taken out; the
    filter less the fundamental's delay on the recorded ram otherwise); the residual is the
    simulated response channels seen through it."""
    import dataclasses

    import jax.numpy as jnp

    import pantojax as pj
    from fit._loss import residuals, window_arrays
    from fit._run import build_problem, prepare, start_nuisance
    from fit._spec import parse_fit_spec
    from fit.diagnose.windows import concat_windows

    cfg = pj.load_config(str(tiny["config"]))
    spec = parse_fit_spec(cfg)
    prep = prepare(spec, pj.load_dataset(spec.dataset))
    W = prep.W_fit
    sh = R.FilterShape(0.2, 4.0, 1.0, 0.0, R._min_phase(0.2, 4.0))
    filt = R.RecorderFilter(np.linspace(0, 0.5, 11), np.ones(11), 1e-5, 0.01, True, sh)
    freqs = {rid: 5.0 + i for i, rid in enumerate(W.run_ids)}
    Wf = R.through_recorder(W, filt, freqs)
    n, dt = W.t.shape[1], float(W.t[0, 1] - W.t[0, 0])
    periodic = [rf.method == "periodic" for rf in W.ram_fits]
    assert any(periodic)
    for k in range(W.n_windows):
        ri = W.run[k]
        want = R.correction(sh, n, freqs[W.run_ids[ri]] * dt, whole=periodic[ri])
        np.testing.assert_allclose(Wf.response_filter[k], want, rtol=0, atol=1e-15)
        if periodic[ri]:
            un = R.unfiltered_ram(W.ram_fits[ri], sh)
            np.testing.assert_allclose(Wf.ram[k], un.at(W.t[k])[0], rtol=0, atol=1e-15)
            assert np.max(np.abs(Wf.ram[k] - W.ram[k])) > 1e-6  # the filter's lag taken out
        else:
            np.testing.assert_array_equal(Wf.ram[k], W.ram[k])
    assert R.through_recorder(W, dataclasses.replace(filt, detected=False), freqs) is W
    assert R.through_recorder(Wf, filt, freqs) is Wf  # not twice
    prob, start = build_problem(cfg, prep)
    u = prob.from_params(jnp.asarray(start))
    V = jnp.asarray(start_nuisance(W, False))
    scale = np.asarray(prob.scale)[None, :, None]
    shape = (W.n_windows, len(prob.channels), n)
    bare = dataclasses.replace(Wf, response_filter=None)  # its drive, without the map
    r, _ = residuals(prob, u, V, window_arrays(bare))
    rf, _ = residuals(prob, u, V, window_arrays(Wf))
    assert np.all(W.mask == 1)
    sim = np.asarray(r).reshape(shape) / scale + W.target
    sim_f = np.einsum("kij,kcj->kci", Wf.response_filter, sim)
    assert np.max(np.abs(sim_f - sim)) > 1e-7  # the map changes the 5-7 Hz responses
    np.testing.assert_allclose(np.asarray(rf).reshape(shape), (sim_f - W.target) * scale,
                               rtol=1e-9, atol=1e-9)
    both = concat_windows(Wf, Wf)
    assert both.response_filter.shape == (2 * W.n_windows, n, n)
    with pytest.raises(ValueError, match="recorder"):
        concat_windows(Wf, W)


@pytest.mark.parametrize("f0_hz", [3.0, 13.0, 18.0])
def test_unfiltered_ram_is_the_drive_before_the_filter(f0_hz):
    """A drive with 2nd and 3rd harmonics, recorded through a 4th-order Butterworth at a
    fifth of the rate (closed form, harmonic by harmonic) with 10 um of white noise: the
    periodic smoother with the filter taken out (`unfiltered_ram`) gives the drive itself to
    within the smoother's noise (the recorded ram is off by the filter's lag: up to 1 mm at
    18 Hz), in `at` and in `apply` alike."""
    corner = 0.2
    sh = R.FilterShape(corner, 4.0, 1.0, 0.0, R._min_phase(corner, 4.0))
    t = np.arange(int(4.5 * RATE) + 1) / RATE
    amp, ph = np.array([1.5e-3, 6e-5, 3e-5]), np.array([0.3, 1.0, -2.0])
    k = np.arange(1, 4)
    H = _analog_butterworth(k * f0_hz / RATE, corner, 4)
    drive = sum(a * np.cos(2 * np.pi * kk * f0_hz * t + p) for a, kk, p in zip(amp, k, ph))
    rec = sum(a * abs(h) * np.cos(2 * np.pi * kk * f0_hz * t + p + np.angle(h))
              for a, kk, p, h in zip(amp, k, ph, H))  # fmt: skip
    noise = np.random.default_rng(5).normal(0.0, 1e-5, t.size)
    rf = fit_ram(t, rec + noise, f0_hz, mode="periodic")
    un = R.unfiltered_ram(rf, sh)
    assert un is not None and un.harmonics >= 3
    inner = slice(50, -50)
    lag = np.sqrt(np.mean((rf.smoothed - drive)[inner] ** 2))
    err = np.sqrt(np.mean((un.smoothed - drive)[inner] ** 2))
    assert err < 3 * rf.error_sd_m
    assert lag > 30 * err or f0_hz < 5  # the filter's lag is what was taken out
    np.testing.assert_allclose(un.at(t[inner])[0], un.smoothed[inner], atol=1e-12)
    np.testing.assert_allclose(un.apply(rec + noise), un.smoothed, atol=1e-12)
    assert R.unfiltered_ram(un, sh) is un  # not twice
    assert R.unfiltered_ram(fit_ram(t, rec + noise, f0_hz, mode="local"), sh) is None


def test_whole_correction_is_the_filter_itself():
    """`correction(whole=True)` shows a sine-driven response with harmonics as the filter
    (analog Butterworth, closed form) does, delay included, to 5 % of the change it makes."""
    n, corner, f0 = 250, 83.0 / 500.0, 15.5 / 500.0  # 500 Hz records
    sh = R.FilterShape(corner, 4.0, 1.0, 0.0, R._min_phase(corner, 4.0))
    F = R.correction(sh, n, f0, whole=True)
    s, k = np.arange(n), np.arange(1, 6)
    amp = np.array([1.0, 0.3, 0.2, 0.1, 0.06])
    ph = np.random.default_rng(3).uniform(-np.pi, np.pi, k.size)
    H = _analog_butterworth(k * f0, corner, 4)
    x = sum(a * np.cos(2 * np.pi * kk * f0 * s + p) for a, kk, p in zip(amp, k, ph))
    want = sum(a * abs(h) * np.cos(2 * np.pi * kk * f0 * s + p + np.angle(h))
               for a, kk, p, h in zip(amp, k, ph, H))  # fmt: skip
    change = np.sqrt(np.mean((x - want) ** 2))
    assert change > 0.1  # the fundamental's delay is kept
    assert np.sqrt(np.mean((F @ x - want) ** 2)) < 0.05 * change
