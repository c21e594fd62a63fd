"""The diagnosis of runs started from rest: their slow settling looks like drift in the
records alone, and must not be taken out of the data as drift (it once made a false alarm
of the model's own runs)."""

import numpy as np
import pytest
import yaml
from conftest import selfmade_dataset
from test_diagnose import SHIPPED, _run_diagnose

import pantojax as pj
from fit.diagnose.noise_model import remove_record_drift
from fit.diagnose.options import DEFAULTS
from fit.diagnose.stats import estimate_frequency

FREQS = (1.0, 2.0, 3.0, 5.0, 7.0, 9.0, 11.0, 13.0, 16.0, 20.0)
HELD = [3.0, 9.0, 16.0]


@pytest.mark.slow
def test_settling_from_rest_is_not_drift(tmp_path):
    """With the records' "drift" subtracted, this very dataset was `unexplained` (baseline
    B_h, K_f and m_red pulled off, held-out gap 0.016 against a floor of about 0.01)."""
    model = pj.load_config("bs129.yaml").model
    data = selfmade_dataset(tmp_path / "data", model, FREQS, duration=10.0, seed=5)
    doc = yaml.safe_load(SHIPPED.read_text())
    doc["fit"].update(dataset=str(data), split={"heldout_hz": HELD, "fit_max_hz": 100.0},
                      windows={"length_s": 0.5, "per_run": 2, "skip_s": 1.0})
    doc["diagnose"] = {"test_hz": HELD}
    cfg = tmp_path / "diag.yaml"
    cfg.write_text(yaml.safe_dump(doc, sort_keys=False))
    # the precondition: the records alone show the settling as slow "drift"
    ds = pj.load_dataset(data)
    freqs = {r.id: estimate_frequency(r) for r in ds.runs}

    class _Spec:
        channels, skip_s = ("frame_m", "head_rel_m"), 1.0

    seen, _, _ = remove_record_drift(ds, _Spec, freqs, DEFAULTS)
    assert max(e["amplitude_m"] for e in seen) > 1e-4
    d = _run_diagnose(cfg)
    assert d["verdict"] == "no_significant_gap", d["verdict"]
    assert d["noise"]["records_drift"]  # seen, and fitted around (offsets), not subtracted
    truth = {k: float(np.asarray(pj.leaf_getter(f"{s}.{k}")(model)))
             for s, k in (("head", "K_h"), ("head", "B_h"), ("head", "BRKWY"), ("rig", "K_f"),
                          ("rig", "m_red"))}
    for k, v in d["baseline"]["parameters"].items():
        assert v == pytest.approx(truth[k], rel=0.01), (k, v, truth[k])
