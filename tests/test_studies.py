"""Studies: chunked vmapped grids, the linear 2-mass model driven like the nonlinear one,
gradient sensitivities against finite differences, the `study` command, and (slow) the
thesis's Chapter 2 statements."""

import json

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import one_error

import pantojax as pj
from pantojax import studies as st
from pantojax.__main__ import main
from pantojax._simulate import SolverOptions
from pantojax._suspension import spring_force

HEIGHT = 2.0
# One small grid shared by the API and CLI tests, so both hit one compilation: 2 values of
# B_hc x 2 frequencies in chunks of 3 (the second chunk is padded).
GRID = dict(
    params={"head.B_hc": [0.0, 20.0]},
    frequencies=[1.0, 3.0],
    amplitudes=[0.01],
    duration=1.0,
    settle=0.5,
    chunk_size=3,
    hold_uplift=90.0,
)
GRID_ARGV = [
    "study",
    "grid",
    "--param",
    "head.B_hc=0,20",
    "--freq",
    "1,3",
    "--amplitude",
    "0.01",
    "--duration",
    "1",
    "--settle",
    "0.5",
    "--chunk-size",
    "3",
]


@pytest.fixture(scope="module")
def model():
    return pj.load_config("bs129.yaml").model


@pytest.fixture(scope="module")
def grid(model):
    n0 = st.trace_counts()["chunk"]
    res = st.run_grid(model, height=HEIGHT, **GRID)
    return res, st.trace_counts()["chunk"] - n0


def _run(capsys, *argv):
    rc = main(list(argv))
    out, err = capsys.readouterr()
    return rc, out, err



# ---------------------------------------------------------------------------------------
# Grids


def test_grid_is_tidy_and_compiles_once(grid, tmp_path):
    res, compiles = grid
    assert compiles <= 1  # two chunks (one padded), one compilation
    assert len(res) == 4 and res.settings["chunks"] == 2
    assert res.param_keys == ("head.B_hc",)
    # rows: parameter set slowest, then frequency
    np.testing.assert_array_equal(res.columns["head.B_hc"], [0, 0, 20, 20])
    np.testing.assert_array_equal(res.columns["frequency_hz"], [1, 3, 1, 3])
    assert res.columns["ok"].all()
    for m in st.METRICS:
        assert np.all(np.isfinite(res.columns[m])), m
    assert np.all(res.columns["loss_of_contact_fraction"] >= 0)
    assert np.all(res.columns["loss_of_contact_fraction"] <= 1)
    np.testing.assert_allclose(res.columns["static_contact_force_N"], 90.0, atol=1e-9)
    # 1 Hz, 1 cm: the 90 N uplift keeps contact; 3 Hz, 1 cm (3.6 m/s^2) does not
    one, three = res.select(frequency_hz=1.0), res.select(frequency_hz=3.0)
    assert np.all(res.columns["loss_of_contact_fraction"][one] == 0)
    assert np.all(res.columns["loss_of_contact_fraction"][three] > 0.1)
    res.write_csv(tmp_path / "g.csv")
    res.write_json(tmp_path / "g.json")
    lines = (tmp_path / "g.csv").read_text().splitlines()
    assert lines[0].split(",")[:3] == ["head.B_hc", "frequency_hz", "amplitude_m"]
    assert len(lines) == 5
    doc = json.loads((tmp_path / "g.json").read_text())
    assert len(doc["rows"]) == 4 and doc["rows"][3]["head.B_hc"] == 20.0


def test_grid_point_matches_a_single_simulation(grid, model):
    res, _ = grid
    i = res.select(head__B_hc=20.0, frequency_hz=3.0)[0]
    m = eqx.tree_at(lambda q: q.head.Bhc, model, jnp.asarray(20.0))
    m = pj.calibrate_preten(m, HEIGHT, 90.0)
    load = pj.WireLoad(pj.Sine(0.01, 3.0), st.WIRE_STIFFNESS, st.WIRE_DAMPING)
    sim = pj.simulate(m, load, height=HEIGHT, duration=1.0)
    eq = pj.equilibrium(m, HEIGHT, load)
    p0 = pj.rest_penetration(eq.F_c, st.WIRE_STIFFNESS, m.smoothing.contact)
    ref = st.sharp_metrics(sim.channels, sim.ts >= 0.5, "wire", p0)
    for k in st.METRICS:
        np.testing.assert_allclose(
            res.columns[k][i], float(ref[k]), rtol=1e-4, atol=1e-7, err_msg=k
        )


def test_bad_study_arguments_are_named(model):
    with pytest.raises(pj.InputError, match="head.Bhc.*did you mean 'head.B_hc'"):
        st.run_grid(
            model, height=HEIGHT, params={"head.Bhc": [1.0]}, frequencies=[1.0], amplitudes=[0.01]
        )
    with pytest.raises(ValueError, match="settle"):
        st.run_grid(
            model, height=HEIGHT, frequencies=[1.0], amplitudes=[0.01], duration=1.0, settle=2.0
        )
    with pytest.raises(ValueError, match="contact"):
        st.run_grid(model, height=HEIGHT, frequencies=[1.0], amplitudes=[0.01], contact="x")
    with pytest.raises(ValueError, match="one length"):
        st.run_points(model, height=HEIGHT, frequencies=[1.0, 2.0], amplitudes=[0.1, 0.2, 0.3])


# ---------------------------------------------------------------------------------------
# Model variants and the linear model


def test_linear_suspension_keeps_rest_and_has_slope_K_h(model):
    eff = pj.LinearSuspension(HEIGHT)
    eq = pj.equilibrium(model, HEIGHT, pj.WireLoad(pj.Sine(0.0, 1.0), 1e5))
    hd = model.head

    def total(z):
        kin = type("K", (), {"z": jnp.asarray(z)})()
        extra = eff.terms(model, kin, jnp.zeros(0), None, None).suspension
        return spring_force(hd, z) + extra

    assert abs(float(total(eq.z)) - float(eq.F_h)) < 1e-9  # same preload at rest
    for dz in (-0.03, -1e-4, 2e-4, 0.01):  # linear across all three regions of (3.1)
        np.testing.assert_allclose(
            float(total(eq.z + dz)), float(eq.F_h) - float(hd.Kh) * dz, rtol=1e-12, atol=1e-9
        )


def test_linear_runs_reach_the_frequency_response(model):
    # Two-sided spring contact: the whole system is linear, so after the transient the
    # diffrax run must follow the steady state of frequency_response exactly.
    f, a, k, c = 3.0, 0.01, st.WIRE_STIFFNESS, st.WIRE_DAMPING
    ts, ch = st.linear_runs(
        model,
        height=HEIGHT,
        frequencies=[f],
        amplitudes=[a],
        duration=8.0,
        contact="spring",
        stiffness=k,
        damping=c,
        options=SolverOptions(rtol=1e-9, atol=1e-12),
    )
    lin = pj.linearise(model, HEIGHT)
    H = pj.frequency_response(lin, [f], Kf=k, cf=c)[0]
    late = ts >= 6.0
    w = 2 * np.pi * f
    for name, h in (("frame_m", H[0]), ("head_m", H[1])):
        ref = a * np.abs(h) * np.sin(w * ts + np.angle(h))
        err = np.max(np.abs(ch[name][0][late] - ref[late]))
        assert err < 1e-4 * a * np.abs(h), name


def test_smooth_metrics_approach_the_sharp_ones():
    ts = jnp.linspace(0.0, 2.0, 2001)
    Fc = 90.0 + 200.0 * jnp.sin(2 * jnp.pi * ts)
    ch = {
        "contact_force_N": Fc,
        "frame_m": 0.02 * jnp.sin(2 * jnp.pi * ts),
        "suspension_force_N": 220.0 + 100.0 * jnp.cos(2 * jnp.pi * ts),
    }
    mask = ts >= 0.0
    sm = st.smooth_metrics(ch, mask, "spring", force_width=1e-3, p=512)
    lost = float(jnp.mean(Fc < 0))
    assert abs(float(sm["loss_of_contact_smooth"]) - lost) < 1e-3
    assert abs(float(sm["contact_force_rms_N"]) - 200.0 / np.sqrt(2)) < 0.1
    assert abs(float(sm["frame_peak_smooth_m"]) - 0.02) < 0.02 * 0.02
    assert abs(float(sm["suspension_force_peak_smooth_N"]) - 320.0) < 320.0 * 0.02
    # one-sided wire: F_c >= 0 and 2 smooth_step(-F_c) is 1 without contact
    wire = st.smooth_metrics(
        {**ch, "contact_force_N": jnp.maximum(Fc, 0.0)}, mask, "wire", force_width=1e-3, p=16
    )
    assert abs(float(wire["loss_of_contact_smooth"]) - lost) < 2e-3


# ---------------------------------------------------------------------------------------
# Gradient sensitivities


def test_sensitivities_match_finite_differences(model):
    keys = ["head.K_h", "head.BRKWY", "frame.m2"]
    kw = dict(
        height=HEIGHT,
        frequencies=[4.0],
        keys=keys,
        duration=1.5,
        settle=0.5,
        hold_uplift=90.0,
        chunk_size=1,
        options=SolverOptions(rtol=1e-10, atol=1e-12, adjoint="forward"),
    )
    res = st.sensitivities(model, **kw)
    h = 1e-5
    for j, k in enumerate(keys):
        v = float(st.get_value(model, k))
        up = st.sensitivities(st.set_value(model, k, v * (1 + h)), **kw)
        dn = st.sensitivities(st.set_value(model, k, v * (1 - h)), **kw)
        for m in st.SENSITIVITY_METRICS:
            fd = (up.metrics[m][0] - dn.metrics[m][0]) / (2 * h) / res.metrics[m][0]
            ad = res.elasticity[m][0, j]
            assert abs(ad - fd) < 1e-3 * max(1.0, abs(fd)), (k, m, ad, fd)
    assert np.abs(res.elasticity["contact_force_rms_N"]).max() > 0.05
    ranked = res.ranking("contact_force_rms_N")
    assert [r["parameter"] for r in ranked] != [] and len(ranked) == len(keys)


def test_physical_keys_cover_frame_head_rig():
    keys = st.physical_keys()
    assert len(keys) == 28 and "frame.PRETEN" in keys and "rig.m_red" in keys
    assert not any(k.startswith(("smoothing.", "environment.")) for k in keys)


# ---------------------------------------------------------------------------------------
# The command


def test_cli_grid_json_reuses_the_compiled_chunk(grid, capsys):
    res, _ = grid
    n0 = st.trace_counts()["chunk"]
    rc, out, err = _run(capsys, *GRID_ARGV, "--json")
    assert rc == 0 and err == ""
    assert st.trace_counts()["chunk"] == n0  # the config calibrates: the same spec as `grid`
    doc = json.loads(out)
    assert len(doc["rows"]) == 4
    np.testing.assert_allclose(
        [r["contact_force_peak_N"] for r in doc["rows"]],
        res.columns["contact_force_peak_N"],
        rtol=1e-12,
    )


def test_cli_grid_out_refuses_a_non_empty_folder(grid, capsys, tmp_path):
    out = tmp_path / "res"
    rc, stdout, _ = _run(capsys, *GRID_ARGV, "--out", str(out))
    assert rc == 0
    assert {p.name for p in out.iterdir()} == {"grid.csv", "grid.json", "grid.png"}
    assert all(p.stat().st_size < 200_000 for p in out.iterdir())
    assert "4 points" in stdout
    rc, _, err = _run(capsys, *GRID_ARGV, "--out", str(out))
    assert rc == 2 and "--out" in one_error(err) and "not empty" in err
    rc, _, _ = _run(capsys, *GRID_ARGV, "--out", str(out), "--overwrite")
    assert rc == 0


@pytest.mark.parametrize(
    "argv, where, what",
    [
        (["grid", "--param", "head.Bhc=1,2"], "--param", "did you mean 'head.B_hc'"),
        (["grid", "--param", "head.B_hc"], "--param", "KEY=V1,V2"),
        (["grid", "--param", "head.B_hc=1,x"], "--param head.B_hc", "'1,x'"),
        (["grid", "--param", "head.K_h=0"], "--param head.K_h", "must be > 0"),
        (["grid", "--param", "head.B_h=-1"], "--param head.B_h", "must be >= 0"),
        (["grid", "--freq", "1,-2"], "--freq", "-2 must be > 0"),
        (["grid", "--freq", "nan"], "--freq", "not finite"),
        (["grid", "--amplitude", ""], "--amplitude", "no numbers"),
        (["grid", "--duration", "1", "--settle", "1"], "--settle", "[0, --duration"),
        (["grid", "--height", "9"], "--height", "outside the reachable range"),
        (["grid", "--stiffness", "0"], "--stiffness", "must be > 0"),
        (["grid", "--chunk-size", "0"], "--chunk-size", ">= 1"),
        (["grid", "--rtol", "2"], "--rtol", "(0, 1)"),
        (["grid", "--contact", "glue"], "study grid", "invalid choice"),
        (
            ["sensitivity", "--params", "head.K_h,smoothing.contact"],
            "--params",
            "not a physical parameter",
        ),
        (["sensitivity", "--params", "head.Kh"], "--params", "did you mean"),
        (["scale", "--n", "0"], "--n", ">= 1"),
        (["scale", "--spread", "1.5"], "--spread", "[0, 1)"),
        (["chapter2", "--window", "0"], "--window", "(0, --duration]"),
        ([], "study", "choose a study"),
    ],
)
def test_cli_bad_input_is_one_line_exit_2(capsys, argv, where, what):
    rc, out, err = _run(capsys, "study", *argv)
    line = one_error(err)
    assert rc == 2 and out == ""
    assert where in line and what in line, line


def test_cli_unfinished_points_are_reported(capsys):
    rc, out, err = _run(
        capsys,
        "study",
        "grid",
        "--freq",
        "5",
        "--duration",
        "0.5",
        "--settle",
        "0",
        "--max-steps",
        "20",
        "--json",
    )
    assert rc == 1
    doc = json.loads(out)  # still one document on stdout, with the failed row marked
    assert doc["rows"][0]["ok"] is False and doc["rows"][0]["contact_force_peak_N"] is None
    assert "did not finish" in one_error(err)


# ---------------------------------------------------------------------------------------
# Slow: Chapter 2, the sensitivity and scale commands


@pytest.fixture(scope="module")
def chapter2_doc(tmp_path_factory):
    out = tmp_path_factory.mktemp("ch2") / "out"
    rc = main(["study", "chapter2", "--out", str(out)])
    assert rc == 0
    return out, json.loads((out / "chapter2.json").read_text())


def _claim(doc, figure):
    return next(c for c in doc["claims"] if c["figure"] == figure)


@pytest.mark.slow
def test_chapter2_writes_every_figure_and_table(chapter2_doc):
    out, doc = chapter2_doc
    names = {p.name for p in out.iterdir()}
    for n in (
        "fig2_10-15_model_comparison.png",
        "linear_adequacy.png",
        "fig2_16-17_stops.png",
        "fig2_18-19_head_friction.png",
        "fig2_20-21_base_friction.png",
        "fig2_22-23_baseline.png",
        "model_comparison.csv",
        "adequacy_sweep.csv",
        "stops.csv",
        "head_friction.csv",
        "base_friction.csv",
        "baseline.csv",
    ):
        assert n in names, n
    assert all((out / n).stat().st_size < 200_000 for n in names if n.endswith(".png"))
    assert doc["settings"]["all_ok"]


@pytest.mark.slow
def test_chapter2_linear_model_adequate_at_1cm_not_at_30cm(chapter2_doc):
    _, doc = chapter2_doc
    sweep = {round(r["amplitude_m"], 2): r for r in doc["tables"]["adequacy_sweep"]}
    assert sweep[0.01]["nrms_head_geometry_window"] < 0.01
    assert sweep[0.01]["nrms_head_full_window"] < st.ADEQUATE_NRMS
    assert sweep[0.30]["nrms_head_geometry_window"] > st.ADEQUATE_NRMS
    assert sweep[0.30]["nrms_head_full_window"] > st.ADEQUATE_NRMS
    # the geometric nonlinearity alone: adequate to at least 15 cm (the thesis: ~20 cm)
    assert doc["threshold"]["first_inadequate_m"]["geometry_only"] >= 0.15
    assert _claim(doc, "2.10, 2.13-2.15")["agrees"]


@pytest.mark.slow
def test_chapter2_stops_lose_contact_longer(chapter2_doc):
    _, doc = chapter2_doc
    stops, linear = doc["tables"]["stops"]
    assert stops["loss_of_contact_fraction"] > linear["loss_of_contact_fraction"] + 0.05
    assert stops["separation_max_m"] > linear["separation_max_m"]
    assert _claim(doc, "2.16")["agrees"]


@pytest.mark.slow
def test_chapter2_base_friction_changes_little(chapter2_doc):
    _, doc = chapter2_doc
    peaks = [r["contact_force_peak_N"] for r in doc["tables"]["base_friction"]]
    for trio in (peaks[:3], peaks[3:]):  # linear suspension, and with stops
        assert (max(trio) - min(trio)) / np.mean(trio) < 0.15
        assert all(700.0 < p < 1500.0 for p in trio)  # "approximately 1000 N"


@pytest.mark.slow
def test_chapter2_head_friction_changes_peaks_little(chapter2_doc):
    # The thesis says head friction raises the contact-force spikes (Fig. 2.19). This model
    # does not show it (docs/studies.md: friction of 10-20 N cannot shape a ~1000 N impact
    # whose force is set by the contact stiffness, the head mass and the impact speed);
    # what it shows, and what is checked here, is a change of a few per cent.
    _, doc = chapter2_doc
    peaks = [r["contact_force_peak_N"] for r in doc["tables"]["head_friction"]]
    for trio in (peaks[:3], peaks[3:]):
        assert (max(trio) - min(trio)) / np.mean(trio) < 0.10


@pytest.mark.slow
def test_cli_sensitivity_json(capsys):
    rc, out, err = _run(
        capsys,
        "study",
        "sensitivity",
        "--freq",
        "3,6",
        "--params",
        "head.K_h,frame.B_b,rig.K_f",
        "--duration",
        "2",
        "--settle",
        "1",
        "--json",
    )
    assert rc == 0 and err == ""
    doc = json.loads(out)
    assert set(doc["ranking"]) == set(st.SENSITIVITY_METRICS)
    top = doc["ranking"]["contact_force_rms_N"]
    assert top[0]["parameter"] == "head.K_h"
    assert top[-1]["parameter"] == "rig.K_f" and top[-1]["rms_elasticity"] == 0.0


@pytest.mark.slow
def test_cli_scale_reports_time_and_memory(capsys):
    rc, out, err = _run(
        capsys, "study", "scale", "--n", "4", "--duration", "1.5", "--chunk-size", "16", "--json"
    )
    assert rc == 0 and err == ""
    r = json.loads(out)["resources"]
    assert r["points"] == 4 * 17 and r["all_ok"]
    assert r["elapsed_s"] > 0 and r["cpu_s"] > 0
    assert r["peak_rss_mb"] >= r["rss_before_mb"] > 0


@pytest.mark.slow
def test_map_batching_gives_the_vmapped_rows(grid, model):
    res, _ = grid
    mapped = st.run_grid(model, height=HEIGHT, batch="map", **GRID)
    assert mapped.settings["batch"] == "map"
    for k in st.METRICS:
        np.testing.assert_allclose(mapped.columns[k], res.columns[k], rtol=1e-4, atol=1e-7)
