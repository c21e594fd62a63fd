"""The benchmark's independent rig simulator (`benchmarks/rigsim`): it shares no code with
pantojax, and with no effect planted it agrees with pantojax's simulate on the same ram."""

import ast
from pathlib import Path

import equinox as eqx
import numpy as np
import pytest

import pantojax as pj
from benchmarks.rigsim import _frame, _lanes, _make, _record, _rig

PKG = Path(__file__).resolve().parent.parent / "benchmarks" / "rigsim"


def test_imports_neither_pantojax_nor_fit():
    for f in PKG.glob("*.py"):
        for node in ast.walk(ast.parse(f.read_text())):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0:
                names = [node.module or ""]
            for n in names:
                assert n.split(".")[0] not in ("pantojax", "fit", "jax", "equinox"), (f, n)


def _truth_model(cfg):
    """pantojax's model with the rigsim rig's true values (friction-free, see _lanes)."""
    model = pj.load_config(_frame.CONFIG).model
    lane = _lanes.base(cfg)
    get = lambda m: (  # noqa: E731
        m.head.Kh,
        m.head.Bh,
        m.head.brkwy,
        m.rig.Kf,
        m.rig.m_red,
        m.head.Bhc,
        m.frame.Bbc,
    )
    vals = [lane[k] for k in ("Kh", "Bh", "brkwy", "Kf", "m_red", "Bhc", "Bbc")]
    return eqx.tree_at(get, model, tuple(np.float64(v) for v in vals))


def test_frame_against_thesis_numbers():
    cfg = _frame.read_config()
    fr = _lanes.frame_for(cfg)
    M, _ = _frame.inertia_and_lever(fr, np.array([1.0, 2.0, 3.0]))
    # Table 2.1's M_F (21.0 / 22.5 / 29.7 kg; pantojax 21.16 / 22.77 / 30.07)
    np.testing.assert_allclose(M, [21.16, 22.77, 30.07], atol=0.01)
    uplift = -_frame.dV(fr, 2.0) - cfg["head"]["m_h"] * fr.g
    assert abs(uplift - 90.0) < 1e-6  # PRETEN calibrated as the config asks


def test_rest_is_an_equilibrium_with_every_effect():
    cfg = _frame.read_config()
    tab = _frame.tables(_lanes.frame_for(cfg), (1.3, 2.0))
    lanes = []
    for h in (1.3, 2.0):
        ln = _lanes.base(cfg)
        ln.update(H=h)
        for kind, v in (("link_mode", 1.0), ("head_mode", 0.3), ("bar_flex", 40.0),
                        ("stop_stiff", (2e6, 3e-5)), ("head_friction", 8.0)):  # fmt: skip
            _make.apply(ln, kind, v, cfg)
        lanes.append(ln)
    L = _lanes.stack(lanes, tab)
    d = _rig.rates(0.0, _rig.initial_state(L), L, tab)
    assert np.max(np.abs(d)) < 1e-9


def test_dahl_bristle_is_rate_independent():
    b = np.array([0.3e-6, -0.8e-6])
    one = _rig._dahl(b, np.array([2e-6, -5e-7]), 1e-6)
    half = np.array([1e-6, -2.5e-7])
    two = _rig._dahl(_rig._dahl(b, half, 1e-6), half, 1e-6)
    np.testing.assert_allclose(one, two, rtol=1e-12)


@pytest.mark.slow  # about 45 s on 2 cores (a rigsim sweep and a pantojax sweep)
def test_null_rig_agrees_with_pantojax():
    """Same ram (the benchmark's command: fade-in, harmonics, off-nominal frequency), no
    effect: the two simulators agree to far below the sensor noise (15-20 um)."""
    cfg = _frame.read_config()
    heights, runs = (1.3, 2.6), (0, 6)  # 3 and 18 Hz nominal
    tab = _frame.tables(_lanes.frame_for(cfg), heights)
    cmds, _ = _make.rams(7)
    lanes = []
    for h in heights:
        for i in runs:
            ln = _lanes.base(cfg)
            ln.update(cmds[i], H=h)
            lanes.append(ln)
    L = _lanes.stack(lanes, tab)
    t, fm, hm = _rig.integrate(L, tab, duration=1.5, rate_hz=8000.0, save_every=4)
    model = _truth_model(cfg)
    row = 0
    for h in heights:
        for i in runs:
            one = {k: L[k][row] for k in cmds[0]} | {"ramp": 0.5}
            ram = _rig.command(one, t)[0]
            sim = pj.simulate(model, pj.RamLoad(pj.trace(t, ram)), height=h, ts=t)
            for ch, mine in (("frame_m", fm[row]), ("head_rel_m", hm[row])):
                ref = np.asarray(sim.channels[ch])
                assert np.std(ref) > 1e-4  # the run moves
                rms = np.sqrt(np.mean((ref - mine) ** 2))
                assert rms < 0.5e-6, (h, i, ch, rms)  # measured 0.01-0.15 um
            row += 1


@pytest.mark.slow
def test_integrator_converged():
    """Halving the step changes a run with stops, friction, flex and modes by < 0.5 um."""
    cfg = _frame.read_config()
    tab = _frame.tables(_lanes.frame_for(cfg), (2.0,))
    cmds, _ = _make.rams(3)
    lanes = []
    for i in (1, 5):
        ln = _lanes.base(cfg)
        ln.update(cmds[i])
        for kind, v in (("link_mode", 1.0), ("bar_flex", 35.0), ("stop_stiff", (6e6, 3e-5)),
                        ("head_friction", 8.0), ("frame_friction", 2.0)):  # fmt: skip
            _make.apply(ln, kind, v, cfg)
        lanes.append(ln)
    L = _lanes.stack(lanes, tab)
    _, f8, h8 = _rig.integrate(L, tab, duration=2.0, rate_hz=8000.0, save_every=4)
    _, f16, h16 = _rig.integrate(L, tab, duration=2.0, rate_hz=16000.0, save_every=8)
    assert np.max(np.abs(f8 - f16)) < 0.5e-6
    assert np.max(np.abs(h8 - h16)) < 0.5e-6


def test_lag_filter_is_the_continuous_lag():
    """Steady state of 18 Hz through a 3 ms lag at 2 kHz: gain and phase of 1 / (1 + tau s)."""
    rate, f, tau = 2000.0, 18.0, 3e-3
    t = np.arange(int(2.0 * rate)) / rate
    y = _record.lag(np.sin(2 * np.pi * f * t)[None, :], tau, rate)[0]
    tail = t > 1.0
    X = np.column_stack([np.sin(2 * np.pi * f * t), np.cos(2 * np.pi * f * t)])[tail]
    a, b = np.linalg.lstsq(X, y[tail], rcond=None)[0]
    wt = 2 * np.pi * f * tau
    np.testing.assert_allclose(np.hypot(a, b), 1 / np.sqrt(1 + wt**2), rtol=2e-3)
    np.testing.assert_allclose(np.arctan2(b, a), -np.arctan(wt), atol=2e-3)


def test_recorder_artefacts():
    rate, step = 2000.0, 8
    t = (np.arange(int(3.0 * rate)) / rate)[None, :]
    x = 1e-3 * np.sin(2 * np.pi * 5.0 * t) * np.ones((2, 1))
    rec = dict(aa_hz=50.0, bits=10, pickup_m=2e-5, pickup_hz=60.0, drift_m=3e-5)
    y = _record.channel(x, rate=rate, step=step, sigma=1.5e-5, rng=np.random.default_rng(0),
                        rec=rec, t=t)  # fmt: skip
    assert y.shape == (2, x.shape[1] // step) and np.all(np.isfinite(y))
    q = 2 * _record.FULL_SCALE_M / 2**10
    np.testing.assert_allclose(y / q, np.round(y / q), atol=1e-9)  # on the converter's steps


@pytest.mark.parametrize(
    "argv, cause",
    [
        (["--rate-hz", "300"], "--rate-hz must divide 2000"),
        (["--frequencies", "3", "200"], "--frequencies must lie in (0, 125) Hz"),
        (["--frequencies", "3", "6", "--test-hz", "3", "6"], "--test-hz must name some"),
        (["--amplitude-m", "0.2"], "--amplitude-m must lie in"),
    ],
)
def test_variant_options_are_checked_before_any_work(tmp_path, capsys, argv, cause):
    from benchmarks.rigsim.__main__ import main

    rc = main(["--write-case", "null-0-ram5um", "--out", str(tmp_path / "d"), *argv])
    assert rc == 2
    assert cause in capsys.readouterr().err
    assert not (tmp_path / "d").exists()


@pytest.mark.slow
def test_a_variant_is_recorded_as_asked_and_its_rebuild_command_says_so(tmp_path):
    """Height, amplitude, rate, duration and frequencies other than the benchmark's."""
    import yaml

    from benchmarks.rigsim import _make
    from benchmarks.rigsim.__main__ import main

    saved = {k: getattr(_make, k) for k in ("AMPLITUDE_M", "RATE_HZ", "DURATION_S", "FREQS",
                                           "TEST_HZ")}  # fmt: skip
    try:
        out = tmp_path / "d"
        assert main(["--write-case", "null-0-ram5um", "--out", str(out), "--height", "2.4",
                     "--amplitude-m", "0.004", "--rate-hz", "500", "--duration-s", "1.6",
                     "--frequencies", "4", "9"]) == 0  # fmt: skip
    finally:
        for k, v in saved.items():
            setattr(_make, k, v)
    man = yaml.safe_load((out / "manifest.yaml").read_text())
    assert man["operating_height_m"] == 2.4
    assert [r["frequency_hz"] for r in man["runs"]] == [4.0, 9.0]
    assert all(r["amplitude_m"] == 0.004 for r in man["runs"])
    assert "--height 2.4 --amplitude-m 0.004 --rate-hz 500" in man["provenance"]
    t = np.loadtxt(out / "r0.csv", delimiter=",", comments="#", skiprows=2, usecols=0)
    assert t[1] - t[0] == pytest.approx(1 / 500) and t[-1] == pytest.approx(1.6)
    cfg = yaml.safe_load((out / "diagnose.yaml").read_text())
    assert cfg["diagnose"]["test_hz"] == [9.0]


@pytest.mark.slow  # about 25 s on 2 cores
def test_commanded_runs_agree_with_pantojax():
    """Runs driven by a stated command (a sine from rest, no fade-in; a sampled trace
    through its spline), as the test-design benchmark drives them: rigsim and pantojax's
    simulate on the same ram agree to far below the sensor noise."""
    from scipy.interpolate import CubicSpline

    from benchmarks.rigsim import simulate_commanded, truth

    cfg = _frame.read_config()
    tt = np.arange(0.0, 1.2, 1e-3)
    tr = 0.005 * np.sin(2 * np.pi * 4 * tt) + 0.004 * np.sin(2 * np.pi * 9 * tt + 1.0)
    cmds = [{"sines": [(19.0, 0.01, 0.0)]}, {"trace": (tt, tr)}]
    t, ch = simulate_commanded(cmds, cfg, lead_s=0.4, duration_s=0.6, rate_hz=500.0)
    assert t.size == 301 and ch["frame_m"].shape == (2, 301)
    model = _truth_model(cfg)
    assert truth(cfg)["head.K_h"] == float(model.head.Kh)
    ts = np.arange(0.0, 1.0 + 1e-9, 1 / 2000)
    rams = [0.01 * np.sin(2 * np.pi * 19.0 * ts), CubicSpline(tt, tr, bc_type="natural")(ts)]
    for i, ram in enumerate(rams):
        sim = pj.simulate(model, pj.RamLoad(pj.trace(ts, ram)), height=2.0, ts=ts)
        for k in ("frame_m", "head_rel_m", "ram_m"):
            ref = np.asarray(sim.channels[k])[800::4]
            assert np.std(ref) > 1e-4  # the run moves
            rms = np.sqrt(np.mean((ref - ch[k][i]) ** 2))
            assert rms < 0.5e-6, (i, k, rms)  # 0.002-0.07 um with a tight solver (1.5 s)
