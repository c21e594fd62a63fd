"""The sensors' offsets common to every run (fit/_offsets.py): the score test's size and
power on a linear problem with the fit's block structure, and the main job on records
whose zero is off (before: K_h 17 % low on a null sweep of the independent simulator,
with nothing said)."""

import numpy as np
import pytest
import yaml

import pantojax as pj
from fit import fit
from fit._offsets import ALPHA, _moved_start, carries, columns, score_test, shifted
from fit._windows import cut_windows

K, C, N, P = 24, 2, 40, 3  # windows, channels, samples per channel, globals


def _linear_fit(rng, offset):
    """(r, A, B, S) at the least-squares fit of a linear problem without offsets: globals
    shared by all windows, two nuisance columns per window, noise plus `offset` (C,) per
    channel in the data."""
    mask = np.ones((K, C, N))
    S = columns(type("W", (), {"target": mask, "mask": mask})())
    A = rng.normal(size=(K, C * N, P))
    B = rng.normal(size=(K, C * N, 2))
    y = rng.normal(size=(K, C * N)) + S @ offset
    # the joint least-squares fit of globals and nuisance, as one dense problem
    X = np.zeros((K * C * N, P + 2 * K))
    X[:, :P] = A.reshape(-1, P)
    for k in range(K):
        X[k * C * N:(k + 1) * C * N, P + 2 * k:P + 2 * k + 2] = B[k]
    coef, *_ = np.linalg.lstsq(X, y.reshape(-1), rcond=None)
    r = (X @ coef - y.reshape(-1)).reshape(K, C * N)
    return (r, A, B), S


def test_the_score_test_holds_its_level_and_finds_an_offset():
    rng = np.random.default_rng(0)
    p_null = [score_test(*_linear_fit(rng, np.zeros(C)))[1] for _ in range(300)]
    rate = np.mean(np.asarray(p_null) < 0.05)
    assert 0.02 < rate < 0.10, rate  # about 0.05 (the clustered variance, K = 24)
    # a tenth of the noise's sd on one channel, in all 24 x 40 samples: found
    _, p = score_test(*_linear_fit(rng, np.array([0.1, 0.0])))
    assert p < ALPHA, p


@pytest.mark.parametrize("share_fit, share_heldout, kept", [
    (0.977, 0.996, True),  # rigsim zero-0: the offsets are all that is wrong
    (0.030, 0.009, False),  # bs129-sweep: they do not carry to the held-out runs
    (0.070, 0.373, False),  # rigsim impact damping 400: they carry, but are a part of it
    (0.900, 0.400, False),
])
def test_offsets_are_kept_when_they_carry_and_are_most_of_the_misfit(share_fit, share_heldout,
                                                                     kept):
    assert carries(share_fit, share_heldout) is kept


def test_offsets_leave_the_windows_and_move_into_the_start_offsets():
    ds = pj.load_dataset("datasets/bs129-mini")
    W = cut_windows(ds, ("f06",), channels=("frame_m", "head_rel_m"), length_s=0.5,
                    per_run=2, skip_s=1.0, rate_hz=250.0, ram_smoothing="none")
    offs = {"frame_m": 2e-4, "head_rel_m": -1e-4}
    Ws = shifted(W, offs)
    seen = W.mask > 0
    np.testing.assert_allclose((W.target - Ws.target)[:, 0][seen[:, 0]], 2e-4)
    np.testing.assert_allclose((W.target - Ws.target)[:, 1][seen[:, 1]], -1e-4)
    np.testing.assert_allclose(W.pos0 - Ws.pos0, [[2e-4, -1e-4]] * W.n_windows)
    assert np.all(Ws.target[~seen] == W.target[~seen])  # missing samples stay as they were
    assert shifted(W, offs, positions=False).pos0 is not W.pos0
    np.testing.assert_array_equal(shifted(W, offs, positions=False).pos0, W.pos0)
    # the start the model is given stays the same: pos0 + start offsets
    V = np.zeros((W.n_windows, 4))
    Vs = _moved_start(V, offs)
    np.testing.assert_allclose(Ws.pos0 + Vs[:, 2:4], W.pos0 + V[:, 2:4])
    np.testing.assert_array_equal(_moved_start(np.zeros((2, 2)), offs), np.zeros((2, 2)))


def _offset_copy(tiny, root, offsets):
    """The tiny dataset with constant offsets added to its response channels, and a config
    fitting it."""
    ds = pj.load_dataset(tiny["dataset"])
    runs = []
    for r in ds.runs:
        ch = {c: v + offsets.get(c, 0.0) for c, v in r.channels.items()}
        runs.append(pj.Run(id=r.id, file=None, frequency_hz=r.frequency_hz,
                           amplitude_m=r.amplitude_m, t_s=r.t_s, channels=ch))
    out = pj.write_dataset(root / "ds", "tiny-offset", runs, description="tiny + offsets",
                           synthetic=True, operating_height_m=2.0,
                           provenance="pantojax rig model + noise + sensor offsets (tests)")
    doc = dict(tiny["doc"])
    doc["fit"] = {**doc["fit"], "dataset": str(out), "output": str(root / "results")}
    cfg = root / "offset.yaml"
    cfg.write_text(yaml.safe_dump(doc))
    return cfg


def test_a_sensor_offset_is_found_and_taken_out(tiny, tmp_path):
    planted = {"frame_m": 1.5e-4, "head_rel_m": -8e-5}
    clean = fit(tiny["config"]).to_json()
    assert clean["artefacts"]["sensor_offsets"]["tested"]
    assert not clean["artefacts"]["sensor_offsets"]["kept"]
    got = fit(_offset_copy(tiny, tmp_path, planted)).to_json()
    so = got["artefacts"]["sensor_offsets"]
    assert so["kept"] and so["p_value"] < ALPHA, so
    for c, v in planted.items():
        assert so["offsets_m"][c] == pytest.approx(v, abs=max(3 * so["stderr_m"][c], 3e-6))
    # the parameters are those of the clean records, and so are the gaps
    for name, p in clean["parameters"].items():
        q = got["parameters"][name]
        assert abs(q["value"] - p["value"]) < max(p["stderr"], 1e-4 * abs(p["value"])), name
    assert got["heldout_gap"]["all"] == pytest.approx(clean["heldout_gap"]["all"], rel=0.05)


def test_a_fitted_json_s_kept_offsets_are_read_back(tmp_path):
    """`fit diagnose --fitted` takes out the offsets that fit took out (its values were
    fitted to the corrected records); a file without them, or with them not kept, gives
    none; a damaged entry is one error naming it."""
    import json

    from fit._spec import FitSpec
    from fit.diagnose.baseline import fitted_offsets
    from pantojax import InputError

    spec = FitSpec(dataset="d", parameters=(), bounds={}, start={}, units={})
    path = tmp_path / "fitted.json"

    def offsets(so):
        path.write_text(json.dumps({"parameters": {}, "artefacts": {"sensor_offsets": so}}))
        return fitted_offsets(str(path), spec)

    kept = {"kept": True, "offsets_m": {"frame_m": 2e-4, "head_rel_m": -1e-4, "ram_m": 1.0}}
    assert offsets(kept) == {"frame_m": 2e-4, "head_rel_m": -1e-4}
    assert offsets({**kept, "kept": False}) == {}
    assert offsets(None) == {}
    path.write_text(json.dumps({"parameters": {}}))
    assert fitted_offsets(str(path), spec) == {}
    with pytest.raises(InputError, match="offsets_m.frame_m must be a finite number"):
        offsets({**kept, "offsets_m": {"frame_m": "0.2 mm"}})
    with pytest.raises(InputError, match="offsets_m must be a mapping"):
        offsets({**kept, "offsets_m": [0.1]})


def test_the_report_gives_a_sensor_offset_its_sign():
    """A kept offset is one constant in every run: the report says so, with its sign (it
    printed 'run all, 99.9 um' for -99.9 um)."""
    from fit.diagnose.report import summary

    where = [{"kind": "artefact", "what": "sensor offset", "frequency_hz": None,
              "channel": c, "run": "all", "amplitude_m": abs(v), "offset_m": v,
              "stderr_m": 1e-7, "p_value": 0.0, "seen_in": "residual"}
             for c, v in (("frame_m", 2.004e-4), ("head_rel_m", -9.99e-5))]
    doc = {"verdict": "no_significant_gap", "chosen": [], "heldout_gap_before": None,
           "ranking": [], "effects": [], "where": where, "baseline": {}}
    text = summary(doc)
    assert "sensor offset in frame_m, all runs, +200.4 um" in text
    assert "sensor offset in head_rel_m, all runs, -99.9 um" in text


def test_held_out_windows_that_cannot_be_simulated_keep_no_offsets(tiny, tmp_path,
                                                                   monkeypatch):
    """Where the held-out windows cannot be simulated, the offsets are not judged on them
    (an inf cost once read as 'all of it removed'), and fitted.json stays valid JSON."""
    import json

    import fit._offsets as offsets

    def failing(prob, u, W, start_V):
        return np.full(W.n_windows, np.inf), start_V

    monkeypatch.setattr(offsets, "heldout_cost", failing)
    doc = fit(_offset_copy(tiny, tmp_path, {"frame_m": 1.5e-4, "head_rel_m": -8e-5})).to_json()
    so = doc["artefacts"]["sensor_offsets"]
    assert so["p_value"] < ALPHA and not so["kept"]
    assert "could not be simulated in some held-out windows" in so["reason"]
    json.dumps(doc, allow_nan=False)
