"""The main job's recorder artefacts (fit/_artefacts.py): mains pickup and drifting sensors
found in the records and taken out before the fit, so that they do not bend the parameters;
records without them fitted exactly as before."""

import json

import numpy as np
import pytest
import yaml
from conftest import selfmade_dataset
from test_fit import START, TRUTH, _config_doc, _model_with

import pantojax as pj
from fit import FitInputs
from fit.__main__ import main

FREQS = (4.0, 6.0, 9.0, 12.0, 7.0)
LINE_HZ, LINE_M = 50.0, 3e-5  # 3 x the sensors' noise
DRIFT_M = 6e-5  # each sensor's drift over a run: an offset and a ramp (as large as 6 x noise)


def _recorded(clean: pj.Dataset, rng) -> tuple[list, dict]:
    """The clean runs as a drifting recorder with mains pickup would give them; and what
    was added, per (run, channel)."""
    runs, added = [], {}
    for r in clean.runs:
        t, ch = r.t_s, dict(r.channels)
        for c in ("ram_m", "head_rel_m", "frame_m"):
            line = LINE_M * np.sin(2 * np.pi * LINE_HZ * t + rng.uniform(0, 2 * np.pi))
            drift = DRIFT_M * (rng.uniform(-1, 1) + rng.choice([-1, 1]) * t / t[-1])
            added[r.id, c] = (line, drift)
            ch[c] = ch[c] + line + drift
        runs.append(pj.Run(id=r.id, file=None, frequency_hz=r.frequency_hz,
                           amplitude_m=r.amplitude_m, t_s=t, channels=ch))
    return runs, added


@pytest.fixture(scope="module")
def drifting(tmp_path_factory):
    root = tmp_path_factory.mktemp("artefacts")
    clean = pj.load_dataset(selfmade_dataset(root / "clean", _model_with(TRUTH), FREQS,
                                             duration=3.0, seed=7))
    runs, added = _recorded(clean, np.random.default_rng(3))
    ds = pj.write_dataset(root / "ds", "drifting", runs, description="selfmade + artefacts",
                          synthetic=True, operating_height_m=2.0,
                          provenance="pantojax rig model + noise, pickup and drift (tests)")
    doc = _config_doc()
    for k, factor in START.items():
        sec, key = k.split(".")
        doc[sec][key]["value"] = TRUTH[k] * factor
    doc["fit"].update(dataset=str(ds), output=str(root / "results"),
                      split={"heldout_hz": [7.0], "fit_max_hz": 13.5},
                      windows={"length_s": 0.5, "per_run": 3, "skip_s": 0.5})
    cfg = root / "drifting.yaml"
    cfg.write_text(yaml.safe_dump(doc))
    return {"root": root, "config": cfg, "clean": clean, "added": added, "doc": doc}


def test_pickup_is_taken_out_and_drift_seen_in_the_records(drifting):
    inputs = FitInputs.load(drifting["config"])
    a = inputs.artefacts
    assert {e["channel"] for e in a.lines} == {"ram_m", "head_rel_m", "frame_m"}
    for e in a.lines:
        assert e["frequency_hz"] == pytest.approx(LINE_HZ, abs=0.02)
        assert e["amplitude_m"] == pytest.approx(LINE_M, rel=0.1)
        # a 4 Hz run's 25th harmonic of f / 2 lies on the line, and a 9 Hz run's 11th (a
        # strong one, 5.5 f) within 2 / T: a channel that shows half harmonics there (the
        # responses' start from rest) cannot tell the line from the rig and keeps it; the
        # ram, a sine, has none, and the line is told from the harmonics of f
        # (fit.diagnose.noise._line_base)
        assert {"f06", "f12", "f07"} <= set(e["runs"])
        if e["channel"] == "ram_m":
            assert set(e["runs"]) == {"f04", "f06", "f12", "f07", "f09"}
    runs_of = {e["channel"]: set(e["runs"]) for e in a.lines}
    assert a.drift and a.free_offsets and not a.filtered
    doc = a.to_json()
    assert doc["mode"] == "auto" and doc["offsets_profiled"] is True
    json.dumps(doc)  # JSON types only
    # the line is gone from the runs that could tell it, and nothing else was taken out
    for r in inputs.dataset.runs:
        for c in ("head_rel_m", "frame_m"):
            left = r.channel(c) - drifting["clean"].run(r.id).channel(c)
            line, drift = drifting["added"][r.id, c]
            if r.id not in runs_of[c]:
                np.testing.assert_allclose(left, line + drift, rtol=0, atol=2e-11)  # %.9g
            else:
                assert np.std(left - drift) < 0.1 * np.std(line), (r.id, c)


@pytest.mark.slow  # the whole fit: ~40 s (CI's slow step runs it)
def test_the_fit_on_drifting_records_recovers_the_parameters(drifting, capsys):
    rc = main(["--config", str(drifting["config"]), "--json", "--quiet", "--no-figures"])
    out = capsys.readouterr()
    assert rc == 0, out.err
    doc = json.loads(out.out)
    assert doc["artefacts"]["offsets_profiled"] is True
    for key, true in TRUTH.items():
        p = doc["parameters"][key.split(".")[1]]
        assert abs(p["value"] - true) < max(3 * p["stderr_robust"], 0.01 * true), (key, p)


def test_clean_records_are_fitted_as_they_are(tiny):
    """Nothing found in records without artefacts: the dataset object itself is kept (so the
    fit is the one without the search, bit for bit), and `artefacts: none` skips it."""
    inputs = FitInputs.load(tiny["config"])
    assert inputs.artefacts.lines == () and inputs.artefacts.drift == ()
    assert not inputs.artefacts.free_offsets and not inputs.artefacts.filtered
    raw = pj.load_dataset(tiny["dataset"])
    for r, q in zip(inputs.dataset.runs, raw.runs):
        for c in r.channels:
            np.testing.assert_array_equal(r.channel(c), q.channel(c))
    doc = dict(tiny["doc"])
    doc["fit"] = {**doc["fit"], "artefacts": "none"}
    cfg = tiny["root"] / "none.yaml"
    cfg.write_text(yaml.safe_dump(doc))
    assert FitInputs.load(cfg).artefacts.to_json()["mode"] == "none"


def test_a_bad_artefacts_mode_is_one_error_line(tiny, capsys):
    doc = dict(tiny["doc"])
    doc["fit"] = {**doc["fit"], "artefacts": "yes"}
    cfg = tiny["root"] / "bad-artefacts.yaml"
    cfg.write_text(yaml.safe_dump(doc))
    assert main(["--config", str(cfg), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "fit.artefacts must be one of auto, none" in err and "Traceback" not in err


@pytest.mark.slow  # 81 s on 2 cores beside a two-worker benchmark
def test_design_takes_the_records_as_the_fit_does(drifting, capsys):
    """`fit design` reads the data in hand as the main job does: the same artefacts found
    (pickup removed, drift seen), and, the records drifting, its information profiles the
    per-window constants out as the fit will."""
    out = drifting["root"] / "design"
    argv = ["design", "--config", str(drifting["config"]), "--frequencies", "6",
            "--amplitudes", "0.003", "--durations-s", "1.5", "--settle-s", "1",
            "--budget-s", "3", "--quiet", "--json", "--out", str(out)]
    assert main(argv) == 0
    got = json.loads(capsys.readouterr().out)["in_hand"]["artefacts"]
    assert got == json.loads(json.dumps(FitInputs.load(drifting["config"]).artefacts.to_json()))
    assert got["mains_lines"] and got["drift"] and got["offsets_profiled"]
