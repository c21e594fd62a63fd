"""fit.diagnose.noise and .drift: the sensor noise's spectrum, mains lines, drift and sensor
offsets (recorder artefacts)."""

import dataclasses
import math

import numpy as np
import pytest
from scipy import signal

import pantojax as pj
from fit._windows import WindowSet
from fit.diagnose import drift as D
from fit.diagnose import noise as N

RATE = 250.0


def _filtered(rng, size, fc_fraction):
    x = rng.normal(size=size)
    if fc_fraction is not None:
        b, a = signal.butter(4, 2 * fc_fraction)
        x = signal.lfilter(b, a, x)
    return x / x.std()


def test_white_noise_is_left_white():
    rng = np.random.default_rng(0)
    x = _filtered(rng, 40 * 200, None)
    assert N.sensor_acov([x[i * 200 : i * 200 + 126] for i in range(40)], 126) is None


@pytest.mark.parametrize("fc", [0.2, 0.33])
def test_spectrum_of_filtered_noise(fc):
    """Anti-alias-filtered noise (Butterworth, 4th order, at a fifth and a third of the rate):
    its variance and lag-1 correlation recovered from 60 windows of 126 samples."""
    rng = np.random.default_rng(1)
    x = _filtered(rng, 60 * 400, fc)
    series = [x[i * 400 : i * 400 + 126] for i in range(60)]
    g = N.sensor_acov(series, 126)
    assert g is not None
    true = [float(np.mean(x[: x.size - k] * x[k:])) for k in range(4)]
    assert g[0] == pytest.approx(true[0], rel=0.12)
    assert g[1] / g[0] == pytest.approx(true[1] / true[0], abs=0.05)


def test_median_of_exponentials():
    rng = np.random.default_rng(2)
    for k in (5, 14, 15):
        m = np.median(rng.exponential(size=(40000, k)), axis=1).mean()
        assert N.median_exp(k) == pytest.approx(m, rel=0.01)


def _runs(rng, *, line=None, drift=None, n_runs=4, duration=4.5, freqs_hz=None, halves=0.0):
    """Periodic 'recorded' channels (harmonics of each run's f; with `halves`, that share of
    f / 2 too: a period-doubled response), white noise, and optionally a mains line (Hz, m,
    channels) and a drift (m, channel, run index); `freqs_hz`: the runs' frequencies."""
    t = np.arange(int(duration * RATE) + 1) / RATE
    runs, freqs = [], {}
    for i in range(n_runs):
        f = 3.0 + 4.7 * i + rng.uniform(-0.1, 0.1) if freqs_hz is None else freqs_hz[i]
        ch = {}
        for c, a in (("frame_m", 1e-3), ("head_rel_m", 5e-4)):
            w = 2 * np.pi * f * t
            x = a * (np.sin(w + i) + 0.1 * np.sin(2 * w) + 0.05 * np.cos(3 * w)
                     + halves * np.sin(w / 2 + 1))
            ch[c] = x + rng.normal(0, 1.5e-5, t.size)
        if line is not None:
            fl, amp, chans = line
            for c in chans:
                ch[c] = ch[c] + amp * np.sin(2 * np.pi * fl * t + rng.uniform(0, 6))
        if drift is not None and drift[2] == i:
            ch[drift[1]] = ch[drift[1]] + drift[0] * (t / t[-1]) ** 2
        ch["ram_m"] = 1.5e-3 * np.sin(2 * np.pi * f * t)
        rid = f"r{i}"
        freqs[rid] = f
        runs.append(pj.Run(id=rid, file=None, frequency_hz=round(f), amplitude_m=1.5e-3, t_s=t,
                           channels=ch, actual_frequency_hz=f))
    ds = pj.Dataset(name="t", description="test", synthetic=True, provenance="tests",
                    operating_height_m=2.0, runs=tuple(runs))
    return ds, freqs


CHANNELS = ("frame_m", "head_rel_m")


def test_no_line_in_clean_data():
    for seed in (3, 6, 7):
        ds, freqs = _runs(np.random.default_rng(seed))
        entries, corr = N.find_lines(ds, freqs, channels=CHANNELS)
        assert entries == [] and corr == {}


def test_mains_line_found_measured_and_removed():
    rng = np.random.default_rng(4)
    ds, freqs = _runs(rng, line=(50.04, 2e-5, ("frame_m",)))
    entries, corr = N.find_lines(ds, freqs, channels=CHANNELS)
    assert len(entries) == 1
    e = entries[0]
    assert e["kind"] == "artefact" and e["channel"] == "frame_m"
    assert e["frequency_hz"] == pytest.approx(50.04, abs=0.01)
    assert e["amplitude_m"] == pytest.approx(2e-5, rel=0.1)
    clean = N.clean_dataset(ds, corr)
    r = clean.runs[0]
    amp, *_ = N.line_amplitude(r.t_s, r.channel("frame_m"), freqs[r.id], 50.04, RATE)
    assert amp < 2e-6


def _windows(rng, drift_rate, n_runs=3, per_run=3, n=126, offset=0.0):
    """A residual-like WindowSet: model 0, data = white noise (+ a drift in run 1's head
    channel, m/s, through the run's mid-time 2.25 s, and an offset, m, in run 2's frame)."""
    t, target, run = [], [], []
    for ri in range(n_runs):
        for k in range(per_run):
            tw = 1.0 + 1.2 * k + np.arange(n) / RATE
            x = rng.normal(0, 1.5e-5, (2, n))
            if ri == 1:
                x[1] += drift_rate * (tw - 2.25)
            if ri == 2:
                x[0] += offset
            t.append(tw)
            target.append(x)
            run.append(ri)
    K = len(t)
    W = WindowSet(t=np.asarray(t), ram=np.zeros((K, n)), target=np.asarray(target),
                  mask=np.ones((K, 2, n)), pos0=np.zeros((K, 2)), rate0=np.zeros((K, 2)),
                  run=np.asarray(run), run_ids=tuple(f"r{i}" for i in range(n_runs)),
                  channels=CHANNELS)
    model = {c: np.zeros((K, n)) for c in CHANNELS}
    spans = {f"r{i}": (0.0, 4.5) for i in range(n_runs)}
    return W, model, spans


class _FakeRuns:
    """What `drift_series` reads of a dataset: each run's sample times."""

    def __init__(self, t):
        self.t = t

    def run(self, rid):
        return pj.Run(id=rid, file=None, frequency_hz=1.0, amplitude_m=None, t_s=self.t,
                      channels={})


def test_drift_found_in_its_run_only():
    rng = np.random.default_rng(5)
    W, model, spans = _windows(rng, 2e-5)  # 90 um over the run's 4.5 s
    sigma = {c: 1.5e-5 for c in CHANNELS}
    entries, corr = D.residual_drift(W, model, spans, sigma_m=sigma)
    assert [(e["what"], e["channel"], e["run"]) for e in entries] == [
        ("drift", "head_rel_m", "r1")
    ]
    assert entries[0]["rate_m_s"] == pytest.approx(2e-5, rel=0.1)
    assert entries[0]["amplitude_m"] == pytest.approx(9e-5, rel=0.15)
    assert abs(entries[0]["offset_m"]) < 5e-6
    b, tm, half = corr["r1", "head_rel_m"]
    assert tm == pytest.approx(2.25) and half == pytest.approx(2.25)
    ds_t = np.linspace(0.0, 4.5, 46)
    got = D.drift_series(_FakeRuns(ds_t), corr)["r1", "head_rel_m"]
    assert np.max(np.abs(got - 2e-5 * (ds_t - 2.25))) < 1e-5
    # none in white noise alone
    W0, model0, _ = _windows(np.random.default_rng(6), 0.0)
    assert D.residual_drift(W0, model0, spans, sigma_m=sigma) == ([], {})


def test_sensor_offset_found_and_removed():
    """A constant 30 um offset (twice the noise sd) on one run's frame channel: with
    `offsets`, found with its size, no slope, and removed from every sample of that run;
    with only its constant fitted, the same."""
    W, model, spans = _windows(np.random.default_rng(9), 0.0, offset=3e-5)
    sigma = {c: 1.5e-5 for c in CHANNELS}
    # looked for only where asked (a record that drifts): else the run's mean is kept
    assert D.residual_drift(W, model, spans, sigma_m=sigma) == ([], {})
    entries, corr = D.residual_drift(W, model, spans, sigma_m=sigma, offsets=True)
    assert [(e["channel"], e["run"]) for e in entries] == [("frame_m", "r2")]
    assert entries[0]["offset_m"] == pytest.approx(3e-5, rel=0.1)
    assert abs(entries[0]["rate_m_s"]) < 3e-6
    ds_t = np.linspace(0.0, 4.5, 46)
    got = D.drift_series(_FakeRuns(ds_t), corr)["r2", "frame_m"]
    assert np.max(np.abs(got - 3e-5)) < 6e-6
    only = {(f"r{i}", c) for i in range(3) for c in CHANNELS}
    e2, c2 = D.residual_drift(W, model, spans, sigma_m=sigma, offsets=True, offsets_only=only)
    assert [(e["channel"], e["run"]) for e in e2] == [("frame_m", "r2")]
    assert c2["r2", "frame_m"][0][1:].size == 0  # the constant alone
    assert e2[0]["offset_m"] == pytest.approx(entries[0]["offset_m"], rel=0.05)


def _slow(t):
    """A drift no polynomial is: a ramp and part of a 0.15 Hz swing (m)."""
    return 6e-5 * t / t[-1] + 3e-5 * np.sin(2 * np.pi * 0.15 * t + 0.4)


def test_record_drift_found_and_removed():
    """A ramp plus a slow swing on one run's head channel, under a periodic response 30-70
    times larger: found there only, seen in the record, and what is removed is the drift
    (to a few um, after the start skip)."""
    ds, freqs = _runs(np.random.default_rng(8))
    r = ds.runs[2]
    drifted = dict(r.channels, head_rel_m=r.channel("head_rel_m") + _slow(r.t_s))
    runs = list(ds.runs)
    runs[2] = pj.Run(id=r.id, file=None, frequency_hz=r.frequency_hz, amplitude_m=r.amplitude_m,
                     t_s=r.t_s, channels=drifted, actual_frequency_hz=r.actual_frequency_hz)
    ds = pj.Dataset(name="t", description="test", synthetic=True, provenance="tests",
                    operating_height_m=2.0, runs=tuple(runs))
    entries, corr, seen = D.find_drift(ds, freqs, channels=(*CHANNELS, "ram_m"), skip_s=1.0)
    assert len(seen) == 3 * len(ds.runs)
    assert [(e["what"], e["channel"], e["run"], e["seen_in"]) for e in entries] == [
        ("drift", "head_rel_m", "r2", "record")
    ]
    t = r.t_s
    late = t >= 1.0
    truth = _slow(t) - np.mean(_slow(t))
    assert np.max(np.abs(corr["r2", "head_rel_m"][late] - truth[late])) < 5e-6
    assert entries[0]["amplitude_m"] == pytest.approx(np.ptp(truth[late]), rel=0.1)
    clean = N.clean_dataset(ds, corr).runs[2].channel("head_rel_m")
    assert np.max(np.abs((clean - r.channel("head_rel_m"))[late] - np.mean(_slow(t)))) < 5e-6


def test_a_sensor_drifts_in_more_than_one_run():
    """A channel drifting in two runs is a drifting sensor; a slow motion in one run of a
    channel alone is settling (kept apart); a channel recorded in one run only drifts on
    that one run's evidence."""
    def e(run, c):
        return {"run": run, "channel": c, "amplitude_m": 3e-5, "p_value": 1e-4}

    examined = {(r, c) for r in ("r1", "r2", "r3") for c in ("frame_m", "head_rel_m")}
    examined |= {("r1", "ram_m")}
    entries = [e("r1", "frame_m"), e("r3", "frame_m"), e("r2", "head_rel_m"), e("r1", "ram_m")]
    drifting, alone = D.drifting_sensors(entries, examined)
    assert drifting == [entries[0], entries[1], entries[3]]
    assert alone == [entries[2]]
    assert D.drifting_sensors([], examined) == ([], [])


@pytest.mark.parametrize("seed", [3, 6, 7])
def test_no_record_drift_in_periodic_data(seed):
    """What repeats is not drift: a large response with harmonics of f and a subharmonic
    at f / 2 (a rig that halves), and white noise, shows none."""
    ds, freqs = _runs(np.random.default_rng(seed))
    runs = []
    for r in ds.runs:
        f = freqs[r.id]
        sub = 3e-4 * np.sin(np.pi * f * r.t_s + 1.0)
        runs.append(pj.Run(id=r.id, file=None, frequency_hz=r.frequency_hz,
                           amplitude_m=r.amplitude_m, t_s=r.t_s,
                           channels=dict(r.channels, frame_m=r.channel("frame_m") + sub),
                           actual_frequency_hz=f))
    ds = pj.Dataset(name="t", description="test", synthetic=True, provenance="tests",
                    operating_height_m=2.0, runs=tuple(runs))
    assert D.find_drift(ds, freqs, channels=(*CHANNELS, "ram_m"), skip_s=1.0)[:2] == ([], {})


def test_drift_degree_follows_the_run_and_the_drive():
    assert D.drift_degree(3.5, 10.0) == 3
    assert D.drift_degree(20.0, 10.0) == 10
    assert D.drift_degree(10.0, 1.0) == 6  # up to a quarter of a 1 Hz drive
    assert D.drift_degree(10.0, 0.4) == 3
    assert D.drift_degree(1.2, 10.0) == 0  # too short to tell drift from settling


def test_no_record_drift_in_a_short_settling_record():
    """1.2 s after the start of a record whose response still settles (a decaying slow
    transient of 40 um on the frame): no drift estimate at all (too short to tell)."""
    ds, freqs = _runs(np.random.default_rng(10), duration=2.4)
    runs = []
    for r in ds.runs:
        settle = 4e-5 * np.exp(-r.t_s / 0.8)
        runs.append(pj.Run(id=r.id, file=None, frequency_hz=r.frequency_hz,
                           amplitude_m=r.amplitude_m, t_s=r.t_s,
                           channels=dict(r.channels, frame_m=r.channel("frame_m") + settle),
                           actual_frequency_hz=freqs[r.id]))
    ds = pj.Dataset(name="t", description="test", synthetic=True, provenance="tests",
                    operating_height_m=2.0, runs=tuple(runs))
    entries, corr, seen = D.find_drift(ds, freqs, channels=CHANNELS, skip_s=1.2)
    assert (entries, corr, seen) == ([], {}, set())


@pytest.mark.parametrize("halves", [0.0, 0.05])
def test_line_on_a_half_harmonic_of_a_run_that_does_not_period_double(halves):
    """60 Hz pickup and an 8 Hz run: the line is the 15th harmonic of f / 2. A run that does
    not period-double has nothing there, so its line is estimated and removed too; one whose
    response carries f / 2 keeps it (the rig's half harmonics could be there)."""
    rng = np.random.default_rng(8)
    ds, freqs = _runs(rng, line=(60.0, 2e-5, ("frame_m",)), freqs_hz=(3.1, 8.0, 12.7, 17.3),
                      halves=halves)
    ds = dataclasses.replace(ds, runs=tuple(
        dataclasses.replace(r, channels={**r.channels, "frame_m": r.channels["frame_m"] - (
            0.0 if r.id == "r1" else halves * 1e-3 * np.sin(2 * np.pi * freqs[r.id] / 2
                                                            * r.t_s + 1))})
        for r in ds.runs))  # f / 2 in r1 alone  # fmt: skip
    entries, corr = N.find_lines(ds, freqs, channels=CHANNELS)
    assert len(entries) == 1 and entries[0]["frequency_hz"] == pytest.approx(60.0, abs=0.01)
    assert ("r1" in entries[0]["runs"]) == (halves == 0.0)
    r1 = N.clean_dataset(ds, corr).run("r1")
    amp, *_ = N.line_amplitude(r1.t_s, r1.channel("frame_m"), 16.0, 60.0, RATE)  # f's harmonics
    assert (amp < 3e-6) == (halves == 0.0)


def test_a_line_on_a_weak_harmonic_is_removed_with_it():
    """50 Hz pickup in every run: in a 3.125 Hz run the line is the 16th harmonic, which a
    rig barely drives, so the line (and that harmonic with it) is removed there too; the
    pickup left in once failed that run's noise tests. In a 12.5 Hz run it is the 4th
    harmonic, part of the response: that run is left as it is."""
    rng = np.random.default_rng(11)
    ds, freqs = _runs(rng, line=(50.0, 2e-5, ("frame_m",)), freqs_hz=(3.125, 8.9, 12.5, 17.3))
    entries, corr = N.find_lines(ds, freqs, channels=CHANNELS)
    assert len(entries) == 1
    e = entries[0]
    assert e["with_harmonic_runs"] == ["r0"] and set(e["runs"]) == {"r0", "r1", "r3"}
    assert ("r2", "frame_m") not in corr
    clean = N.clean_dataset(ds, corr).run("r0")
    t = clean.t_s
    X = np.stack([np.cos(2 * np.pi * 50.0 * t), np.sin(2 * np.pi * 50.0 * t)], axis=1)
    before = np.linalg.lstsq(X, ds.run("r0").channel("frame_m"), rcond=None)[0]
    after = np.linalg.lstsq(X, clean.channel("frame_m"), rcond=None)[0]
    assert np.hypot(*before) == pytest.approx(2e-5, rel=0.15)
    assert np.hypot(*after) < 2e-6


def test_line_on_a_harmonic_is_not_separable():
    """A line within 2 / T of a harmonic of f / 2 cannot be told from the response."""
    assert not N._separable(12.5, 50.0, 4.5)
    assert N._separable(13.1, 50.0, 4.5)
    assert math.isclose(N.line_frequencies(250.0)[0], 50.0)
    assert N.line_frequencies(250.0) == [50.0, 100.0, 60.0]


@pytest.mark.slow
def test_artefact_only_dataset_has_no_physical_attribution(tmp_path):
    """Nothing withheld, recorded through an anti-alias filter at a quarter of the rate, a
    14-bit A/D and 20 um of 50 Hz pickup on every channel (`benchmarks/recorder.py`): the
    pickup is reported as an artefact, the coloured noise passes the noise tests, and no
    physical effect is named, with the default noise spectrum (`auto`: the filter is seen
    in the ram's noise and colours the sensor noise)."""
    from benchmarks.nullcase import config_for
    from benchmarks.recorder import CASES, make_recorded
    from fit._spec import parse_fit_spec
    from fit.diagnose.diagnosis import diagnose
    from fit.diagnose.options import parse_options

    data = make_recorded(CASES["aaf0.25-14bit-mains50"], tmp_path / "data", 1)
    cfg = pj.load_config(config_for(data, tmp_path))
    spec = parse_fit_spec(cfg)
    opts = parse_options(cfg)
    doc = diagnose(cfg, spec, pj.load_dataset(spec.dataset), opts=opts, log=lambda m: None)
    assert doc["noise"]["recorder_filter"]["detected"]
    assert doc["verdict"] == "no_significant_gap" and doc["chosen"] == []
    assert doc["noise"]["run_channels_with_model_error"] == 0
    lines = [e for e in doc["where"] if e["kind"] == "artefact"]
    assert {e["channel"] for e in lines} == {"frame_m", "head_rel_m", "ram_m"}
    assert all(e["frequency_hz"] == pytest.approx(50.0, abs=0.1) for e in lines)
    assert all(e["amplitude_m"] == pytest.approx(2e-5, rel=0.15) for e in lines)
    assert not [e for e in doc["where"] if e["kind"] == "model_error"]
