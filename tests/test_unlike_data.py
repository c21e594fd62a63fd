"""Datasets unlike the shipped ones (other rates, heights, frequencies and record lengths,
recorder artefacts): what the checks at the edge say about them. Each test names what the
tool did before."""

import numpy as np
import pytest

import pantojax as pj
from fit._checks import check_frequencies


class _Data:
    def __init__(self, *runs):
        self.runs = runs


def _sine_run(f_true, duration, *, frequency_hz, actual=None, rate=250.0):
    t = np.arange(int(round(duration * rate)) + 1) / rate
    ram = 0.0015 * np.sin(2 * np.pi * f_true * t + 0.4)
    return pj.Run(id="r0", file=None, frequency_hz=frequency_hz, amplitude_m=0.0015, t_s=t,
                  channels={"ram_m": ram, "head_rel_m": 0 * t, "frame_m": ram},
                  actual_frequency_hz=actual)


def test_a_run_of_under_two_cycles_is_not_called_mislabelled():
    """A 4.5 s run at 0.3666 Hz (1.6 cycles), rightly labelled, was warned about: 'its ram's
    spectrum peaks at 0.4722 Hz, far from its actual_frequency_hz = 0.3666 Hz' (the
    spectrum was searched only above two cycles a record)."""
    warnings = []
    check_frequencies(_Data(_sine_run(0.3666, 4.5, frequency_hz=0.5, actual=0.3666)),
                      warnings.append)
    assert warnings == []


def test_a_short_run_mislabelled_by_ten_still_warns():
    """The floor does not hide a typo: the ram runs at 5 Hz, the manifest says 0.5."""
    warnings = []
    check_frequencies(_Data(_sine_run(5.0, 4.5, frequency_hz=0.5)), warnings.append)
    assert len(warnings) == 1 and "frequency_hz = 0.5 Hz" in warnings[0], warnings
    assert "peaks at 5" in warnings[0]


def _fitted_json(path, tiny, **dataset):
    """A fitted.json of the tiny problem at its starting values, its dataset block edited."""
    import json

    ds = pj.load_dataset(tiny["dataset"])
    params = {k: {"key": k, "value": v["bounds"][0] * 2}
              for k, v in tiny["doc"]["fit"]["parameters"].items()}
    block = {"path": str(tiny["dataset"]), "name": ds.name, "synthetic": ds.synthetic,
             "provenance": ds.provenance, "operating_height_m": ds.operating_height_m}
    runs = [{"id": r.id, "frequency_hz": r.frequency_hz} for r in ds.runs]
    path.write_text(json.dumps({"dataset": {**block, **dataset}, "parameters": params,
                                "runs": runs}))
    return path


def test_a_baseline_fitted_to_another_dataset_is_a_warning(tiny, tmp_path):
    """A fitted.json of another dataset (another height) was taken as the diagnosis's
    baseline without a word: the gap it then finds is that difference."""
    import fit

    warnings = []
    same = _fitted_json(tmp_path / "same.json", tiny)
    fit.DiagnoseInputs.load(tiny["config"], fitted=same, warn=warnings.append)
    assert warnings == []
    other = _fitted_json(tmp_path / "other.json", tiny, name="rig-b", operating_height_m=2.4)
    fit.DiagnoseInputs.load(tiny["config"], fitted=other, warn=warnings.append)
    assert len(warnings) == 1, warnings
    assert "other.json" in warnings[0] and "'rig-b'" in warnings[0]
    assert "at 2.4 m, not 2 m" in warnings[0]


class _Spec:
    channels = ("frame_m", "head_rel_m")


def _artefact_warnings(edit):
    """check_artefacts' warnings on a 6 Hz run (frame 3 mm, head 1 mm, sensor noise, 12-bit
    over 10 cm) after `edit(t, channels)`."""
    from fit._checks import check_artefacts

    rng = np.random.default_rng(5)
    t = np.arange(1001) / 250.0
    q = 0.1 / 4096
    ch = {"ram_m": 0.0015 * np.sin(2 * np.pi * 6 * t),
          "frame_m": 0.003 * np.sin(2 * np.pi * 6 * t - 0.7),
          "head_rel_m": 0.001 * np.sin(2 * np.pi * 6 * t - 2.0)}
    ch = {c: np.round((x + rng.normal(0, 1e-5, t.size)) / q) * q for c, x in ch.items()}
    edit(t, ch)
    run = pj.Run(id="r6", file=None, frequency_hz=6.0, amplitude_m=0.0015, t_s=t, channels=ch)
    warnings = []
    check_artefacts(_Spec, _Data(run), warnings.append)
    return warnings


def test_a_clean_quantised_record_has_no_artefact_warning():
    assert _artefact_warnings(lambda t, ch: None) == []


def test_spikes_are_a_warning_naming_run_channel_and_time():
    """Five 0.3 m single-sample glitches in frame_m made its gap 1.0 in every band (they
    are most of its signal RMS) with the parameters right, without a word."""
    def edit(t, ch):
        ch["frame_m"][[40, 300, 301, 650, 900]] = 0.3

    (w,) = _artefact_warnings(edit)
    assert "run 'r6'" in w and "frame_m has 5 spike(s)" in w and "0.3 m at t = 0.16 s" in w


def test_a_clipped_frame_is_a_warning_a_coarse_staircase_is_not():
    """frame_m clipped at +-2 mm (a recorder's range) went into the fit as motion."""
    (w,) = _artefact_warnings(lambda t, ch: ch.update(frame_m=np.clip(ch["frame_m"], -1, 0.002)))
    assert "run 'r6'" in w and "frame_m sits at exactly its largest value" in w
    # a ram recorded to 1 mm (5 levels) is a staircase, not a clipped trace
    assert _artefact_warnings(lambda t, ch: ch.update(ram_m=np.round(ch["ram_m"], 3))) == []
    # a head resting on a stop holds one value too: head_rel_m is not judged for clipping
    assert _artefact_warnings(lambda t, ch: ch.update(
        head_rel_m=np.minimum(ch["head_rel_m"], 0.0))) == []


def test_a_ram_not_zeroed_at_rest_is_a_warning():
    """A ram recorded 10 mm off its rest (1.5 mm amplitude) took K_h to 95 900 N/m and every
    gap above 2, with only 'weakly identified' to show for it."""
    (w,) = _artefact_warnings(lambda t, ch: ch.update(ram_m=ch["ram_m"] + 0.01))
    assert "run 'r6'" in w and "ram_m's mean is 10 mm" in w and "static rest" in w


def _run_doc(role, **gaps):
    return {"role": role, "channels": {c: {"rms_residual_m": g * 1e-3, "rms_signal_m": 1e-3}
                                       for c, g in gaps.items()}}


def test_a_channel_the_fit_misses_by_more_than_its_signal_is_a_warning(capsys):
    """A head_rel_m of the wrong sign, frame_m and head_rel_m swapped, or a frame recorded
    3 mm off its rest ended with gaps of 1.2-220 and no word on the likely cause."""
    from types import SimpleNamespace as NS

    from fit._job import _warn, channel_gaps

    result = NS(parameters={}, optimiser={"converged": True},
                windows={"channels": ["frame_m", "head_rel_m"]},
                runs=[_run_doc("fit", frame_m=0.05, head_rel_m=1.4),
                      _run_doc("fit", frame_m=0.02, head_rel_m=1.1),
                      _run_doc("heldout", frame_m=3.0, head_rel_m=0.1)])
    gaps = channel_gaps(result)
    assert abs(gaps["head_rel_m"] - ((1.4**2 + 1.1**2) / 2) ** 0.5) < 1e-12
    _warn(result)
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("warning: channel head_rel_m:"), err
    assert "sign" in err[0] and "1.26 x signal RMS" in err[0]


def test_design_refuses_a_dataset_height_the_linkage_cannot_reach(tiny, tmp_path, capsys):
    """At 3.9 m (above the reachable 3.748 m) `fit design` simulated every candidate, failed
    and blamed the amplitudes: 'no candidate run could be simulated within the sensors'
    ranges; try smaller --amplitudes'."""
    import shutil

    import yaml
    from conftest import refused

    from fit.__main__ import main as fit_main

    ds = tmp_path / "ds"
    shutil.copytree(tiny["dataset"], ds)
    doc = yaml.safe_load((ds / "manifest.yaml").read_text())
    doc["operating_height_m"] = 3.9
    (ds / "manifest.yaml").write_text(yaml.safe_dump(doc, sort_keys=False))
    refused(capsys, fit_main, ["design", "--config", tiny["config"], "--data", ds, "--quiet",
                               "--out", tmp_path / "plan"],
            "manifest.yaml", "operating_height_m = 3.9 m", "reachable",
            roots=[tmp_path, tiny["root"]])


def test_t_s_in_milliseconds_from_a_fast_recorder_is_named(tiny, tmp_path, capsys):
    """A 12 kHz recorder writing milliseconds (steps of 0.083) got the Nyquist refusal
    without the hint: it was given only for steps of 0.2 or more."""
    import shutil

    from conftest import refused

    from fit.__main__ import main as fit_main

    ds = tmp_path / "ds"
    shutil.copytree(tiny["dataset"], ds)
    for p in sorted(ds.glob("*.csv")):
        t, ch = pj.read_trace_csv(p)
        t = t / float(np.median(np.diff(t))) / 12.0  # 12 samples a unit of t_s
        rows = [",".join([f"{t[i]:.12g}"] + [f"{ch[c][i]:.9g}" for c in ch])
                for i in range(len(t))]
        p.write_text("\n".join([",".join(["t_s", *ch]), *rows]) + "\n")
    refused(capsys, fit_main, ["--config", tiny["config"], "--data", ds, "--quiet"],
            "Nyquist", "(12 Hz sampling", "if it is in milliseconds, divide it by 1000",
            roots=[tmp_path, tiny["root"]])


@pytest.mark.slow  # two baselines and score tests: about a minute
def test_the_diagnosis_names_a_channel_it_misses_by_more_than_its_signal(tmp_path,
                                                                        monkeypatch):
    """A frame recorded 3 mm off its rest: the diagnosis took it as physics to explain
    (baseline K_h 3093 against 9963, `unexplained`, nothing in `where` on the cause); its
    baseline now names the channel and the warning says what to check."""
    from test_diagnose import _config, _dataset

    import fit._loss
    from fit._spec import parse_fit_spec
    from fit.diagnose.diagnosis import diagnose
    from fit.diagnose.options import parse_options

    monkeypatch.setattr(fit._loss, "CHUNK", 4)  # four windows: no padding to 16
    good = pj.load_dataset(_dataset(tmp_path / "good", seed=4))
    runs = [dict(id=r.id, frequency_hz=r.frequency_hz, t_s=r.t_s,
                 channels={**r.channels, "frame_m": r.channel("frame_m") + 3e-3})
            for r in good.runs]
    data = pj.write_dataset(tmp_path / "off", "frame-off", runs, description="frame +3 mm",
                            synthetic=True, provenance="tests", operating_height_m=2.0)
    cfg = pj.load_config(str(_config(tmp_path, data)))
    lines = []
    doc = diagnose(cfg, parse_fit_spec(cfg), pj.load_dataset(data), opts=parse_options(cfg),
                   log=lines.append, refit=False)
    assert list(doc["baseline"]["missed_channels"]) == ["frame_m"]
    warn = [m for m in lines if m.startswith("warning: channel frame_m:")]
    assert len(warn) == 1 and "zero" in warn[0]
    # the same records as recorded: nothing named
    cfg = pj.load_config(str(_config(tmp_path, good.root)))
    doc = diagnose(cfg, parse_fit_spec(cfg), good, opts=parse_options(cfg),
                   log=lambda m: None, refit=False)
    assert doc["baseline"]["missed_channels"] == {}
