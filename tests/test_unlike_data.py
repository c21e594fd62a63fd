"""Datasets unlike the shipped ones (other rates, heights, frequencies and record lengths,
recorder artefacts): what the checks at the edge say about them. Each test names what the
tool did before."""

import numpy as np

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
