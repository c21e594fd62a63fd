"""`python -m pantojax simulate`, through the entry point as a user runs it."""

import json

import numpy as np
import pytest
from conftest import one_error

import pantojax as pj
from pantojax.__main__ import main

# One save grid for every run here, so the sine runs share one compilation.
GRID = ("--duration", "0.5", "--sample-rate", "200")


def _run(capsys, *argv):
    rc = main(["simulate", *argv])
    out, err = capsys.readouterr()
    return rc, out, err



def test_writes_a_dataset_csv_and_a_json_summary(capsys, tmp_path):
    out = tmp_path / "f06.csv"
    rc, stdout, err = _run(
        capsys, "--config", "bs129.yaml", "--freq", "6", "--amplitude", "0.005", *GRID,
        "--out", str(out), "--json",
    )  # fmt: skip
    assert rc == 0 and err == ""
    doc = json.loads(stdout)  # nothing but the one document on stdout
    assert doc["status"] == "finished" and doc["num_steps"] > 0 and doc["wall_time_s"] > 0
    assert doc["n_samples"] == 101 and doc["duration_s"] == pytest.approx(0.5)
    assert doc["peak_to_peak"]["ram_m"] == pytest.approx(0.01, rel=1e-3)
    assert doc["head_broke_away"] is True  # 6 Hz, 5 mm: break-away (Sec. 3.5)

    # The file is a run of the dataset format: comments, then the columns it requires.
    text = out.read_text()
    comments = [line for line in text.splitlines() if line.startswith("#")]
    assert "synthetic" in comments[0] and any("bs129.yaml" in c for c in comments)
    assert any(c.startswith("# command: python -m pantojax simulate") for c in comments)
    t, ch = pj.read_trace_csv(out)
    assert list(ch) == [
        "ram_m", "head_rel_m", "frame_m", "base_m", "accel_m_s2", "contact_force_N",
        "suspension_force_N",
    ]  # fmt: skip
    np.testing.assert_allclose(t, np.arange(101) / 200.0, atol=1e-12)

    # The same numbers as the library call.
    cfg = pj.load_config("bs129.yaml")
    sim = pj.simulate(cfg.model, pj.RamLoad(pj.Sine(0.005, 6.0)), height=2.0, ts=t)
    for name in ("ram_m", "head_rel_m", "frame_m"):
        np.testing.assert_allclose(ch[name], np.asarray(sim.channels[name]), atol=1e-11)
        assert doc["peak_to_peak"][name] == pytest.approx(np.ptp(ch[name]), rel=1e-6)

    # Nothing a user wrote is overwritten without being asked.
    rc, _, err = _run(capsys, *GRID, "--out", str(out))
    assert rc == 2 and "--out" in one_error(err) and "exists" in err
    rc, stdout, _ = _run(capsys, *GRID, "--out", str(out), "--overwrite", "--freq", "3")
    assert rc == 0 and "wrote" in stdout
    assert "sine 0.005 m at 3 Hz" in out.read_text()


def test_plot_has_the_three_panels(capsys, tmp_path):
    png = tmp_path / "run.png"
    rc, stdout, _ = _run(capsys, *GRID, "--plot", str(png))
    assert rc == 0 and png.stat().st_size > 10_000
    assert "status: finished" in stdout and "head broke away" in stdout
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize(
    "argv, flag, says",
    [
        (("--duration", "-1"), "--duration", "> 0"),
        (("--duration", "nan"), "--duration", "finite"),
        (("--freq", "0"), "--freq", "> 0"),
        (("--freq", "-3"), "--freq", "> 0"),
        (("--amplitude", "0.06"), "--amplitude", "0.05 m"),
        (("--amplitude", "-0.001"), "--amplitude", "between 0"),
        (("--sample-rate", "10"), "--sample-rate", "twice the frequency"),
        (("--sample-rate", "0"), "--sample-rate", "> 0"),
        (("--duration", "1e5"), "--duration", "samples"),
        (("--max-steps", "0"), "--max-steps", ">= 1"),
        (("--freq", "six"), "simulate", "invalid float"),
        (("--config", "nonesuch.yaml"), "nonesuch.yaml", "not found"),
    ],
)
def test_bad_values_are_one_line_errors(capsys, tmp_path, argv, flag, says):
    out = tmp_path / "x.csv"
    rc, stdout, err = _run(capsys, *argv, "--out", str(out), "--json")
    assert rc == 2 and stdout == ""
    line = one_error(err)
    assert flag in line and says in line
    assert not out.exists()


def _write_trace(path, t, r, header="t_s,ram_m"):
    rows = "\n".join(f"{a:.17g},{b:.17g}" for a, b in zip(t, r))
    path.write_text(f"# a recorded ram\n{header}\n{rows}\n")


def test_ram_trace_drives_the_rig(capsys, tmp_path):
    # A trace of the ideal sine gives the sine's run, to the interpolation's accuracy.
    t = np.arange(101) / 200.0
    trace = tmp_path / "ram.csv"
    _write_trace(trace, t, 0.005 * np.sin(2 * np.pi * 3.0 * t))
    out = tmp_path / "traced.csv"
    rc, stdout, err = _run(capsys, "--ram-trace", str(trace), "--out", str(out), "--json")
    assert rc == 0, err
    doc = json.loads(stdout)
    assert doc["ram"] == f"trace {trace}" and doc["frequency_hz"] is None
    t_out, ch = pj.read_trace_csv(out)
    np.testing.assert_allclose(t_out, t, atol=1e-12)
    cfg = pj.load_config("bs129.yaml")
    sim = pj.simulate(cfg.model, pj.RamLoad(pj.Sine(0.005, 3.0)), height=2.0, ts=t)
    np.testing.assert_allclose(ch["frame_m"], np.asarray(sim.channels["frame_m"]), atol=2e-5)


@pytest.mark.parametrize(
    "content, says",
    [
        ("t_s,head_rel_m\n0,0\n0.1,0\n0.2,0\n0.3,0\n", "missing column ram_m"),
        ("t_s,ram_m\n0,0\n0.1,x\n0.2,0\n0.3,0\n", "line 3"),
        ("t_s,ram_m\n0,0\n0.1,0\n0.1,0\n0.3,0\n", "increase strictly"),
        ("t_s,ram_m\n0,0\n0.1,0.2\n0.2,0\n0.3,0\n", "stroke"),
        ("t_s,ram_m\n0,0\n0.1,0\n", "at least 4"),
        # the dataset reader's hints (they were 'the header row names neither t_s nor ram_m')
        ("T_s,Ram_m\n0,0\n0.1,0\n0.2,0\n0.3,0\n", "other letter case"),
        ("t_s;ram_m\n0;0\n0.1;0\n0.2;0\n0.3;0\n", "separated by semicolons"),
    ],
)
def test_bad_ram_trace_names_file_and_line(capsys, tmp_path, content, says):
    trace = tmp_path / "ram.csv"
    trace.write_text(content)
    rc, _, err = _run(capsys, "--ram-trace", str(trace))
    assert rc == 2
    line = one_error(err)
    assert str(trace) in line and says in line


def test_solver_failure_writes_nothing(capsys, tmp_path):
    out = tmp_path / "f06.csv"
    rc, stdout, err = _run(capsys, *GRID, "--max-steps", "20", "--out", str(out), "--json")
    assert rc == 1 and not out.exists()
    assert json.loads(stdout)["status"] == "max_steps reached"
    assert "raise --max-steps" in one_error(err)


def test_a_ram_trace_off_its_rest_is_a_warning(capsys, tmp_path):
    """A trace recorded 10 mm off the ram's rest (a dataset run not zeroed) drove the rig
    from rest with a 10 mm step at t = 0 without a word: 'head broke away: yes'."""
    t = np.arange(201) / 200.0
    trace = tmp_path / "ram.csv"
    _write_trace(trace, t, 0.0015 * np.sin(2 * np.pi * 3.0 * t + 1.0))
    rc, _, err = _run(capsys, "--ram-trace", str(trace), "--duration", "0.2")
    assert rc == 0 and "warning" not in err, err
    _write_trace(trace, t, 0.01 + 0.0015 * np.sin(2 * np.pi * 3.0 * t + 1.0))
    rc, _, err = _run(capsys, "--ram-trace", str(trace), "--duration", "0.2")
    assert rc == 0, err
    (w,) = [s for s in err.splitlines() if s.startswith("warning")]
    assert "--ram-trace" in w and "mean is 10" in w and "change from rest" in w


@pytest.mark.parametrize("sine", [("--freq", "9"), ("--amplitude", "0.002", "--phase", "1")])
def test_a_sine_option_beside_a_ram_trace_is_refused(capsys, tmp_path, sine):
    """`--ram-trace FILE --freq 9` ran the trace and dropped the 9 Hz without a word."""
    trace = tmp_path / "ram.csv"
    _write_trace(trace, np.arange(101) / 200.0, np.zeros(101))
    rc, out, err = _run(capsys, "--ram-trace", str(trace), *sine)
    assert rc == 2 and out == ""
    line = one_error(err)
    assert line.startswith(f"error: {sine[0]}:") and "--ram-trace" in line


@pytest.mark.parametrize("extra, where", [(("--duration", "10"), "--duration"),
                                          (("--sample-rate", "100"), "--sample-rate")])
def test_a_trace_option_that_cannot_apply_is_refused(capsys, tmp_path, extra, where):
    """`--ram-trace` of a 0.5 s trace with `--duration 10` ran 0.5 s and said nothing of
    the 10 s asked for; `--sample-rate` was dropped the same way."""
    trace = tmp_path / "ram.csv"
    _write_trace(trace, np.arange(101) / 200.0, np.zeros(101))
    out = tmp_path / "run.csv"
    rc, stdout, err = _run(capsys, "--ram-trace", str(trace), *extra, "--out", str(out))
    assert rc == 2 and stdout == "" and not out.exists()
    assert one_error(err).startswith(f"error: {where}:")
    # a duration of the trace's own length, to within a sample, is the whole trace
    rc, _, err = _run(capsys, "--ram-trace", str(trace), "--duration", "0.5")
    assert rc == 0, err


def test_a_ram_trace_that_is_not_utf8_says_so(capsys, tmp_path):
    """It was the codec's own text: "'utf-8' codec can't decode byte 0xb5 ..."."""
    trace = tmp_path / "ram.csv"
    trace.write_bytes(b"# \xb5m\nt_s,ram_m\n0,0\n0.1,0\n0.2,0\n0.3,0\n")
    rc, _, err = _run(capsys, "--ram-trace", str(trace))
    assert rc == 2
    line = one_error(err)
    assert str(trace) in line and "not UTF-8 text" in line and "codec" not in line
