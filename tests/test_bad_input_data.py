"""Bad datasets: files outside the dataset folder, files that are not traces, and data that
load but cannot be right for a fit (Nyquist, dead channels, ram stroke, heights). Each is one
`error:` line naming the run, channel or key, exit 2, nothing written; and valid data that
were refused (non-integer window lengths, timestamp jitter) are accepted."""

import os
import shutil

import numpy as np
import pytest
import yaml
from conftest import refused

import pantojax as pj
from fit.__main__ import main as fit_main
from fit._checks import check_height, window_notes
from fit._spec import parse_fit_spec
from fit._windows import cut_windows


@pytest.fixture
def ds(tiny, tmp_path):
    """A private copy of the tiny dataset, to spoil."""
    d = tmp_path / "ds"
    shutil.copytree(tiny["dataset"], d)
    return d


def _manifest(ds, edit):
    p = ds / "manifest.yaml"
    doc = yaml.safe_load(p.read_text())
    edit(doc)
    p.write_text(yaml.safe_dump(doc, sort_keys=False))


def _column(ds, run, name, fn):
    """Rewrite one CSV column through fn(t, values) -> values."""
    p = ds / f"{run}.csv"
    t, ch = pj.read_trace_csv(p)
    lines = p.read_text().splitlines()
    head = [s for s in lines if s.startswith("#")]
    cols = ["t_s", *ch]
    ch = dict(ch)
    ch[name] = fn(t, ch[name])
    rows = [
        ",".join([f"{t[i]:.12g}"] + [f"{ch[c][i]:.9g}" for c in cols[1:]]) for i in range(len(t))
    ]
    p.write_text("\n".join([*head, ",".join(cols), *rows]) + "\n")


def _fit(capsys, tiny, ds, tmp_path, *causes):
    return refused(capsys, fit_main, ["--config", tiny["config"], "--data", ds, "--quiet"],
                   *causes, roots=[tmp_path, tiny["root"]])


# --- files outside the dataset folder ------------------------------------------------------


def test_a_manifest_path_up_to_etc_passwd_is_refused_without_echo(tiny, ds, tmp_path, capsys):
    _manifest(ds, lambda d: d["runs"][0].update(file="../../../../../../../etc/passwd"))
    line = _fit(capsys, tiny, ds, tmp_path, "runs[0]", "resolves outside the dataset folder")
    assert "root:" not in line


def test_a_foreign_csv_beside_the_dataset_is_refused(tiny, ds, tmp_path, capsys):
    shutil.copy(ds / "f04.csv", tmp_path / "foreign.csv")
    _manifest(ds, lambda d: d["runs"][0].update(file="../foreign.csv"))
    _fit(capsys, tiny, ds, tmp_path, "'../foreign.csv'", "outside the dataset folder")


def test_a_symlink_out_of_the_dataset_is_refused(tiny, ds, tmp_path, capsys):
    shutil.copy(ds / "f04.csv", tmp_path / "elsewhere.csv")
    (ds / "f04.csv").unlink()
    os.symlink(tmp_path / "elsewhere.csv", ds / "f04.csv")
    _fit(capsys, tiny, ds, tmp_path, "'f04.csv'", "after following links")


def test_a_symlink_to_etc_passwd_is_refused_without_echo(tiny, ds, tmp_path, capsys):
    (ds / "f04.csv").unlink()
    os.symlink("/etc/passwd", ds / "f04.csv")
    line = _fit(capsys, tiny, ds, tmp_path, "outside the dataset folder")
    assert "root:" not in line


def test_a_symlink_that_stays_inside_is_fine(ds):
    (ds / "raw").mkdir()
    shutil.move(ds / "f04.csv", ds / "raw" / "f04.csv")
    os.symlink("raw/f04.csv", ds / "f04.csv")
    assert pj.load_dataset(ds).run("f04").n_samples > 100


def test_a_text_file_that_is_not_a_trace_is_not_echoed(tiny, ds, tmp_path, capsys):
    (ds / "notes.txt").write_text("password: hunter2, token s3cr3t\nmore private text\n")
    _manifest(ds, lambda d: d["runs"][0].update(file="notes.txt"))
    (ds / "f04.csv").unlink()
    line = _fit(capsys, tiny, ds, tmp_path, "notes.txt", "not a trace CSV")
    assert "hunter2" not in line and "s3cr3t" not in line


def test_a_binary_file_as_a_run_is_one_line(tiny, ds, tmp_path, capsys):
    (ds / "f04.csv").write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(range(256)))
    _fit(capsys, tiny, ds, tmp_path, "f04.csv", "not UTF-8")


def test_a_long_garbage_cell_is_echoed_only_in_part(tiny, ds, tmp_path, capsys):
    p = ds / "f04.csv"
    lines = p.read_text().splitlines()
    k = next(i for i, s in enumerate(lines) if s.startswith("t_s")) + 3
    cells = lines[k].split(",")
    cells[1] = "SECRET" + "x" * 200
    lines[k] = ",".join(cells)
    p.write_text("\n".join(lines) + "\n")
    line = _fit(capsys, tiny, ds, tmp_path, "f04.csv", f"line {k + 1}", "is not a number")
    assert "x" * 30 not in line


def test_a_manifest_with_a_duplicate_key_names_both_lines(tiny, ds, tmp_path, capsys):
    p = ds / "manifest.yaml"
    p.write_text(p.read_text() + "operating_height_m: 3.0\n")
    _fit(capsys, tiny, ds, tmp_path, "duplicate key 'operating_height_m'", "lines ")


def test_a_latin1_manifest_is_one_line(tiny, ds, tmp_path, capsys):
    p = ds / "manifest.yaml"
    p.write_bytes(p.read_bytes().replace(b"description: ", b"description: caf\xe9 "))
    _fit(capsys, tiny, ds, tmp_path, "manifest.yaml", "not UTF-8")


# --- data that load but cannot be right ----------------------------------------------------


def test_a_nominal_frequency_above_nyquist_is_refused(tiny, ds, tmp_path, capsys):
    """1e6 Hz quietly moved the run from fitted to held out."""
    _manifest(ds, lambda d: d["runs"][1].update(frequency_hz=1.0e6))
    _fit(capsys, tiny, ds, tmp_path, "run 'f06'", "frequency_hz = 1e+06", "Nyquist")


def test_a_run_with_every_channel_at_zero_is_refused(tiny, ds, tmp_path, capsys):
    """The gap was reported as 3518 for a run of zeros."""
    for c in ("ram_m", "head_rel_m", "frame_m"):
        _column(ds, "f06", c, lambda t, x: np.zeros_like(x))
    _fit(capsys, tiny, ds, tmp_path, "run 'f06'", "ram_m is constant")


def test_a_dead_fitted_sensor_is_refused(tiny, ds, tmp_path, capsys):
    _column(ds, "f04", "frame_m", lambda t, x: np.full_like(x, 0.0012))
    _fit(capsys, tiny, ds, tmp_path, "run 'f04'", "frame_m is constant", "dead sensor")


def test_a_fitted_channel_with_no_samples_is_refused(tiny, ds, tmp_path, capsys):
    _column(ds, "f04", "head_rel_m", lambda t, x: np.full_like(x, np.nan))
    _fit(capsys, tiny, ds, tmp_path, "run 'f04'", "head_rel_m has no samples")


def test_a_ram_beyond_its_stroke_is_refused(tiny, ds, tmp_path, capsys):
    _column(ds, "f04", "ram_m", lambda t, x: 0.37 * np.sin(2 * np.pi * 4.0 * t))
    line = _fit(capsys, tiny, ds, tmp_path, "run 'f04'", "ram_m reaches 0.37 m", "stroke")
    assert "at t_s = " in line and "(sample " in line  # where in the record


def test_a_fitted_channel_the_run_lacks_names_fit_channels(tiny, ds, tmp_path, capsys):
    """fit.channels asking for base_m, which the runs do not record: the error named the
    CSV and the channel but not why it was wanted."""
    doc = yaml.safe_load(tiny["config"].read_text())
    doc["fit"]["channels"] = ["frame_m", "base_m"]
    cfg = tmp_path / "base.yaml"
    cfg.write_text(yaml.safe_dump(doc))
    refused(capsys, fit_main, ["--config", cfg, "--data", ds, "--quiet"],
            "no channel 'base_m'", "asked for by fit.channels", roots=[tmp_path, tiny["root"]])


def test_an_unreachable_dataset_height_names_the_height_and_the_range(tiny, ds, tmp_path,
                                                                       capsys):
    """It used to be blamed on the config's starting values and bounds."""
    _manifest(ds, lambda d: d.update(operating_height_m=5.0))
    line = _fit(capsys, tiny, ds, tmp_path, "operating_height_m = 5 m", "reachable")
    assert "starting values" not in line


def test_a_dataset_height_other_than_the_configs_is_used_with_a_warning(tiny, ds):
    _manifest(ds, lambda d: d.update(operating_height_m=2.2))
    warnings = []
    check_height(pj.load_config(str(tiny["config"])), pj.load_dataset(ds), warnings.append)
    assert len(warnings) == 1
    assert "2.2 m" in warnings[0] and "uses the dataset's 2.2 m" in warnings[0]


def test_diagnose_checks_the_dataset_too(tiny, ds, tmp_path, capsys):
    _manifest(ds, lambda d: d.update(operating_height_m=5.0))
    refused(capsys, fit_main, ["diagnose", "--config", tiny["config"], "--data", ds, "--quiet"],
            "operating_height_m = 5 m", roots=[tmp_path, tiny["root"]])


def test_only_held_out_runs_is_refused(tiny, ds, tmp_path, capsys):
    _manifest(ds, lambda d: [r.update(frequency_hz=7.0) for r in d["runs"]])
    _fit(capsys, tiny, ds, tmp_path, "no run is left to fit")


def _times(ds, fn):
    """Rewrite the t_s column of every run through fn(t) -> t."""
    for p in sorted(ds.glob("*.csv")):
        t, ch = pj.read_trace_csv(p)
        head = [s for s in p.read_text().splitlines() if s.startswith("#")]
        t = fn(t)
        rows = [",".join([f"{t[i]:.12g}"] + [f"{ch[c][i]:.9g}" for c in ch]) for i in range(len(t))]
        p.write_text("\n".join([*head, ",".join(["t_s", *ch]), *rows]) + "\n")


def test_t_s_in_milliseconds_is_named_as_the_likely_cause(tiny, ds, tmp_path, capsys):
    """A recorder that writes milliseconds got only 'frequency above the Nyquist frequency'."""
    _times(ds, lambda t: t * 1000.0)
    _fit(capsys, tiny, ds, tmp_path, "Nyquist", "milliseconds", "divide it by 1000")


def test_a_nyquist_refusal_in_seconds_does_not_blame_milliseconds(tiny, ds, tmp_path, capsys):
    _manifest(ds, lambda d: d["runs"][1].update(frequency_hz=1.0e6))
    line = _fit(capsys, tiny, ds, tmp_path, "Nyquist")
    assert "milliseconds" not in line


@pytest.mark.parametrize("sep, what", [(";", "semicolons"), ("\t", "tabs"), (" ", "spaces"),
                                       ("   ", "spaces")])
def test_a_csv_separated_otherwise_than_by_commas_says_so(tiny, ds, tmp_path, capsys, sep, what):
    """It was 'not a trace CSV: the header row names none of t_s, ...'."""
    p = ds / "f06.csv"
    lines = p.read_text().splitlines()
    p.write_text("\n".join(s if s.startswith("#") else s.replace(",", sep) for s in lines))
    _fit(capsys, tiny, ds, tmp_path, "f06.csv", f"separated by {what}", "commas")


def test_a_fitted_channel_with_a_single_sample_is_refused_as_such(tiny, ds, tmp_path, capsys):
    """It was called 'constant (... m throughout): a dead sensor'."""
    _column(ds, "f04", "frame_m", lambda t, x: np.where(np.arange(x.size) == 3, x, np.nan))
    line = _fit(capsys, tiny, ds, tmp_path, "run 'f04'", "frame_m has only 1 of", "samples")
    assert "constant" not in line


@pytest.mark.parametrize("test_hz, cause", [([99.0], "names no run"),
                                            ([4.0, 6.0, 7.0], "names every run")])
def test_diagnose_test_hz_is_checked_before_any_work(tiny, tmp_path, capsys, test_hz, cause):
    """A test_hz naming no run of the dataset was refused only after the baseline fit."""
    doc = dict(tiny["doc"], diagnose={"test_hz": test_hz})
    cfg = tmp_path / "cfg.yaml"
    cfg.write_text(yaml.safe_dump(doc))
    refused(capsys, fit_main, ["diagnose", "--config", cfg, "--quiet", "--out", tmp_path / "o"],
            "cfg.yaml", "diagnose.test_hz", cause, roots=[tmp_path, tiny["root"]])


def test_diagnose_of_a_single_run_is_refused_before_any_work(tiny, ds, tmp_path, capsys):
    """With one run there is nothing to judge the refits on (the split left no test run)."""
    _manifest(ds, lambda d: d.update(runs=d["runs"][:1]))
    for p in ds.glob("*.csv"):
        if p.stem != "f04":
            p.unlink()
    refused(capsys, fit_main, ["diagnose", "--config", tiny["config"], "--data", ds, "--quiet",
                               "--out", tmp_path / "o"],
            "manifest.yaml", "has 1 run", "needs at least 2", roots=[tmp_path, tiny["root"]])


# --- valid data that were refused ----------------------------------------------------------


def _windows(tiny, ds, **win):
    cfg = pj.load_config(str(tiny["config"]))
    spec = parse_fit_spec(cfg, dataset_override=str(ds))
    data = pj.load_dataset(ds)
    kw = dict(channels=spec.channels, length_s=0.3, per_run=3, skip_s=0.5) | win
    return spec, data, cut_windows(data, [r.id for r in data.runs], **kw)


def test_a_window_length_off_the_sample_grid_snaps_to_it(tiny, ds):
    """length_s = 0.333 failed with 'no sample with both frame_m and head_rel_m'."""
    _, data, W = _windows(tiny, ds, length_s=0.333)
    assert W.t.shape[1] == 167 and np.allclose(W.t[:, -1] - W.t[:, 0], 0.332)
    for k in range(W.n_windows):
        run = data.run(W.run_ids[W.run[k]])
        assert run.t_s[0] <= W.t[k, 0] and W.t[k, -1] <= run.t_s[-1] + 1e-12
    assert W.mask.all()


def _drop(ds, run, lo, hi):
    """Remove the samples lo < t < hi of one run (a recorder that dropped them)."""
    p = ds / f"{run}.csv"
    lines = p.read_text().splitlines()
    k = next(i for i, s in enumerate(lines) if s.startswith("t_s"))
    body = [s for s in lines[k + 1 :] if not lo < float(s.split(",")[0]) < hi]
    p.write_text("\n".join([*lines[: k + 1], *body]) + "\n")


def test_no_window_spans_a_gap_in_the_record(tiny, ds):
    """A window across dropped samples was driven by the ram interpolated over the gap (on
    bs129-mini, 1 s dropped from one run took K_h from 8730 to 1580 N/m)."""
    _drop(ds, "f04", 0.6, 0.9)
    _, data, W = _windows(tiny, ds, per_run=2)
    run = data.run("f04")
    lo, hi = run.t_s[:-1], run.t_s[1:]
    gap = (hi - lo) > 2.5 * np.median(hi - lo)
    assert gap.sum() == 1
    for k in np.flatnonzero(np.asarray(W.run_ids)[W.run] == "f04"):
        a, b = W.t[k, 0], W.t[k, -1]
        assert not np.any((a < hi[gap]) & (b > lo[gap])), (a, b)
    assert W.mask[np.asarray(W.run_ids)[W.run] == "f04"].all()  # every sample recorded
    notes = window_notes(parse_fit_spec(pj.load_config(str(tiny["config"]))), data)
    assert any("f04: 1 gap(s) in t_s" in n and "no window spans one" in n for n in notes)
    assert not any("f04: time stamps jitter" in n for n in notes)


def test_a_run_whose_gaps_leave_no_room_for_a_window_is_refused(tiny, ds, tmp_path, capsys):
    for lo in np.arange(0.45, 2.5, 0.25):
        _drop(ds, "f06", lo, lo + 0.05)
    _fit(capsys, tiny, ds, tmp_path, "run 'f06'", "gap(s) in t_s", "no stretch")


def test_timestamp_jitter_is_accepted(tiny, ds):
    rng = np.random.default_rng(5)
    for run in ("f04", "f06", "f07"):
        p = ds / f"{run}.csv"
        lines = p.read_text().splitlines()
        k0 = next(i for i, s in enumerate(lines) if s.startswith("t_s")) + 1
        for k in range(k0, len(lines)):
            t, rest = lines[k].split(",", 1)
            lines[k] = f"{float(t) + rng.uniform(-2e-4, 2e-4) if k > k0 else float(t):.9g},{rest}"
        p.write_text("\n".join(lines) + "\n")
    spec, data, W = _windows(tiny, ds, length_s=0.5, per_run=4)
    assert W.n_windows == 12 and np.isfinite(W.target).all()
    notes = window_notes(spec, data)
    assert any("jitter" in n for n in notes)


def test_the_fit_logs_the_snapped_window_length(tiny, ds, tmp_path, capsys):
    doc = yaml.safe_load(tiny["config"].read_text())
    doc["fit"]["windows"]["length_s"] = 0.301
    doc["fit"]["output"] = str(tmp_path / "results")
    cfg = tmp_path / "c.yaml"
    cfg.write_text(yaml.safe_dump(doc))
    argv = ["--config", cfg, "--data", ds, "--max-iterations", "0", "--no-figures"]
    rc = fit_main([str(a) for a in argv])
    err = capsys.readouterr().err
    assert rc == 0, err
    assert "windows of 0.301 s snap to 0.3 s (151 samples at 500 Hz)" in err


# --- other readers of user files never echo a foreign file ---------------------------------


def test_simulate_ram_trace_naming_a_foreign_file_is_not_echoed(tmp_path, capsys):
    from pantojax.__main__ import main as pj_main

    f = tmp_path / "passwd"
    f.write_text("root:x:0:0:root:/root:/bin/bash\ndaemon:x:1:1::/usr/sbin:/bin/false\n")
    line = refused(capsys, pj_main, ["simulate", "--ram-trace", f, "--out", tmp_path / "r.csv"],
                   "not a ram trace", roots=[tmp_path])
    assert "root:" not in line


def test_webplotdigitizer_import_of_a_foreign_file_echoes_at_most_a_fragment(tmp_path):
    from pantojax.data import import_webplotdigitizer

    secret = "token=" + "s3cr3t" * 10 + "," + "x" * 50
    (tmp_path / "ram.csv").write_text("0,0\n1,1\n" + secret + "\n")
    with pytest.raises(pj.InputError) as e:
        import_webplotdigitizer({"ram_m": str(tmp_path / "ram.csv")}, run_id="r",
                                frequency_hz=1.0, sample_rate_hz=10.0, scale_m=0.01)
    assert "line 3" in str(e.value) and "s3cr3t" * 3 not in str(e.value)


def test_a_window_of_too_many_samples_is_refused_with_a_rate_to_use():
    """A 200 kHz recorder: windows of 0.5 s would hold 100 001 samples each (every window's
    solve and Jacobian held at once); the message names fit.windows.rate_hz and a rate."""
    from types import SimpleNamespace as NS

    from fit._checks import MAX_WINDOW_SAMPLES, check_windows

    run = NS(id="r1", sample_rate_hz=200000.0, frequency_hz=8.0, duration_s=4.0)
    spec = NS(rate_hz=None, window_s=0.5, skip_s=1.0, windows_per_run=2)
    with pytest.raises(pj.InputError) as e:
        check_windows(spec, NS(runs=[run]), "cfg.yaml")
    msg = str(e.value)
    assert "100001 samples" in msg and "fit.windows.rate_hz" in msg and "20000 Hz" in msg
    # and the rate it suggests is accepted
    check_windows(NS(rate_hz=20000.0, window_s=0.5, skip_s=1.0, windows_per_run=2),
                  NS(runs=[run]), "cfg.yaml")
    assert 0.5 * 20000.0 + 1 <= MAX_WINDOW_SAMPLES


def test_a_stated_frequency_far_from_the_rams_is_a_warning(tiny, ds):
    """actual_frequency_hz 61.33 for 6.133 (a typo) sent the ram's smoothing to a local
    fit at 46 Hz and the diagnosis's harmonics to 61 Hz, silently."""
    from fit._checks import check_frequencies

    warnings = []
    check_frequencies(pj.load_dataset(ds), warnings.append)
    assert warnings == []
    _manifest(ds, lambda d: d["runs"][1].update(actual_frequency_hz=61.0))
    _manifest(ds, lambda d: d["runs"][2].update(frequency_hz=3.5))
    check_frequencies(pj.load_dataset(ds), warnings.append)
    assert len(warnings) == 2, warnings
    assert "run 'f06'" in warnings[0] and "actual_frequency_hz = 61 Hz" in warnings[0]
    assert "run 'f07'" in warnings[1] and "frequency_hz = 3.5 Hz" in warnings[1]
    assert all("spectrum peaks at" in w for w in warnings)


@pytest.mark.parametrize(
    "header, causes",
    [
        ("T_S,RAM_M,HEAD_REL_M,FRAME_M", ("other letter case or with units", "exactly as t_s")),
        ("t_s [s],ram_m [m],head_rel_m [m],frame_m [m]", ("with units", "exactly as t_s")),
        ("t_s,ram_m,head_rel_m,frame_m,", ("column 5 of the header has no name",
                                           "ends with a comma")),
    ],
)
def test_a_header_almost_right_says_what_is_wrong(tiny, ds, tmp_path, capsys, header, causes):
    """Upper-case names or names with units were 'not a trace CSV: the header row names
    none of ...'."""
    p = ds / "f06.csv"
    lines = p.read_text().splitlines()
    k = next(i for i, s in enumerate(lines) if s.startswith("t_s"))
    lines[k] = header
    p.write_text("\n".join(lines) + "\n")
    _fit(capsys, tiny, ds, tmp_path, "f06.csv", *causes)


def test_a_diagnosis_burn_in_too_long_for_the_runs_is_refused_naming_it(tiny, tmp_path, capsys):
    """It was refused as 'too short for windows ... (fit.windows)', not naming burn_in_s."""
    doc = dict(tiny["doc"], diagnose={"burn_in_s": 1.8})
    cfg = tmp_path / "cfg.yaml"
    cfg.write_text(yaml.safe_dump(doc))
    refused(capsys, fit_main, ["diagnose", "--config", cfg, "--quiet", "--out", tmp_path / "o"],
            "cfg.yaml", "diagnose.burn_in_s", "too short", roots=[tmp_path, tiny["root"]])


def test_a_record_with_dropped_samples_shows_its_own_frequency(tiny, ds):
    """A 6 Hz run with 2 s dropped was warned about as peaking at 0.53 Hz, 'check the
    manifest': the straight line interpolated over the gap, not the run's motion."""
    from fit._checks import check_frequencies, ram_peak_hz

    _drop(ds, "f07", 0.5, 1.9)
    warnings = []
    data = pj.load_dataset(ds)
    check_frequencies(data, warnings.append)
    assert warnings == []
    run = data.run("f07")
    assert ram_peak_hz(run) == pytest.approx(run.frequency_hz, rel=0.1)
