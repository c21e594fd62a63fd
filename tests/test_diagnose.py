"""fit.diagnose and `python -m fit diagnose`: the score test finds a planted effect, a null
dataset is consistent with noise, the command's JSON and report, bad input."""

import copy
import dataclasses
import importlib
import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

import pantojax as pj
from fit.__main__ import main
from fit._ram import noise_sigma
from fit._run import short_name
from fit._spec import parse_fit_spec
from fit._stats import chi2_sf
from fit.diagnose import effects as E
from fit.diagnose.baseline import fitted_values
from fit.diagnose.diagnosis import diagnose
from fit.diagnose.options import DiagnoseOptions, parse_options
from fit.diagnose.score import column_stats
from fit.diagnose.stats import chi2_1_isf, ljung_box
from fit.diagnose.verdict import _entry, decide, lead_pairs, select_effect

SHIPPED = Path(__file__).resolve().parent.parent / "configs" / "bs129.yaml"
FREQS = (5.0, 9.0, 13.0, 16.0)
NOISE_M = 1.5e-5


def _dataset(root: Path, effects=(), seed=0, height=2.0, amplitude=0.0015, model=None,
             ram_noise=NOISE_M, duration=2.4, drift_m=0.0) -> Path:
    """Four short model-made runs (ideal sine ram slightly off the nominal frequency, white
    noise on every channel, the ram's included), written in the contract format. With
    `drift_m`, every channel of every run also drifts: a ramp of that size over the run and
    half of it as a slow swing (0.1-0.2 Hz), a recorder's zero wandering."""
    model = pj.load_config("bs129.yaml").model if model is None else model
    rng = np.random.default_rng(seed)
    f = np.asarray(FREQS) + rng.uniform(-0.1, 0.1, len(FREQS))
    ph = rng.uniform(0, 2 * np.pi, len(FREQS))
    sim = pj.sweep(
        model,
        frequencies=f,
        amplitudes=amplitude,
        phases=ph,
        height=height,
        duration=duration,
        sample_rate=200.0,
        effects=effects,
    )
    t = np.asarray(sim.ts)[0]
    runs = []
    for i, fn in enumerate(FREQS):
        ch = {
            c: np.asarray(sim.channels[c][i])
            + rng.normal(0, NOISE_M if c != "ram_m" else ram_noise, t.shape)
            for c in ("ram_m", "head_rel_m", "frame_m")
        }
        if drift_m:
            for c in ch:
                sgn, fd, phd = rng.choice((-1.0, 1.0)), rng.uniform(0.1, 0.2), rng.uniform(0, 6.3)
                ch[c] = ch[c] + drift_m * (sgn * t / t[-1] + 0.5 * np.sin(2 * np.pi * fd * t + phd))
        runs.append(dict(id=f"f{int(fn):02d}", frequency_hz=fn, t_s=t, channels=ch))
    return pj.write_dataset(
        root,
        "diag-test",
        runs,
        description="model-made test data",
        synthetic=True,
        provenance="tests/test_diagnose.py",
        operating_height_m=height,
    )


def _config(tmp: Path, data: Path, **diag) -> Path:
    doc = yaml.safe_load(SHIPPED.read_text())
    doc["fit"]["dataset"] = str(data)
    doc["fit"]["split"] = {"heldout_hz": [], "fit_max_hz": 100.0}
    doc["fit"]["windows"] = {"length_s": 0.3, "per_run": 1, "skip_s": 1.2}
    doc["fit"]["optimiser"] = {"max_iterations": 3, "tolerance": 1e-6}
    doc["diagnose"] = {"burn_in_s": 0.4, "refit_iterations": 4, "test_hz": [9.0, 16.0], **diag}
    p = tmp / "diag.yaml"
    p.write_text(yaml.safe_dump(doc, sort_keys=False))
    return p


@pytest.fixture(scope="module", autouse=True)
def _small_chunks():
    """Four windows per compiled call (the tests have four): the default 16 would pad them."""
    import fit._loss

    old, fit._loss.CHUNK = fit._loss.CHUNK, 4
    yield
    fit._loss.CHUNK = old


@pytest.fixture(scope="module")
def null_case(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("null")
    data = _dataset(tmp / "data", seed=1)
    return _config(tmp, data), data


@pytest.fixture(scope="module")
def planted_case(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("planted")
    data = _dataset(tmp / "data", effects=(E.LinkMode(3.0, 14.0, 0.05),), seed=2)
    return _config(tmp, data), data


def _run_diagnose(cfg_path, **kw):
    cfg = pj.load_config(cfg_path)
    spec = parse_fit_spec(cfg)
    ds = pj.load_dataset(spec.dataset)
    return diagnose(cfg, spec, ds, opts=parse_options(cfg), log=lambda m: None, **kw)


@pytest.mark.slow  # about 50 s on 2 cores (a baseline fit and the score test)
def test_score_test_ranks_planted_effect_first(planted_case):
    cfg_path, _ = planted_case
    doc = _run_diagnose(cfg_path, refit=False)
    top = doc["ranking"][0]
    assert top["effect"] == "link_mode" and top["significant"]
    assert top["score"] > 3 * doc["ranking"][1]["score"]
    assert 10.0 <= top["best_grid_hz"] <= 20.0
    assert top["one_step"]["value"] > 0  # the admissible sign: a positive modal mass
    assert not doc["noise"]["consistent_with_noise"]
    assert doc["where"] and doc["where"][0]["frequency_hz"] in (13.0, 16.0)


def test_null_dataset_has_no_significant_gap(null_case):
    cfg_path, _ = null_case
    doc = _run_diagnose(cfg_path)
    assert doc["verdict"] == "no_significant_gap"
    assert doc["chosen"] == [] and doc["where"] == []
    assert not any(e["significant"] for e in doc["ranking"])
    assert doc["noise"]["consistent_with_noise"]
    # the noise model recovers the sensors' noise (white, 15 um) within 20 %
    for e in doc["gap_map"]:
        assert e["noise_m"]["sensor"] == pytest.approx(NOISE_M, rel=0.2)
        assert e["noise_m"]["ram_sensor"] == pytest.approx(NOISE_M, rel=0.2)
        assert e["excess_gap"] < 3 * e["noise_floor"]


def test_command_json_end_to_end(null_case, tmp_path, capsys):
    cfg_path, data = null_case
    out = tmp_path / "report"
    rc = main(["diagnose", "--config", str(cfg_path), "--data", str(data), "--json",
               "--quiet", "--out", str(out)])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    doc = json.loads(captured.out)  # stdout holds the one document and nothing else
    for key in ("verdict", "where", "ranking", "chosen", "heldout_gap_before",
                "heldout_gap_after", "effects", "steps"):
        assert key in doc
    assert isinstance(doc["effects"], list) and isinstance(doc["steps"], list)
    if doc["verdict"] == "explained":
        assert doc["chosen"] == [e["effect"] for e in doc["effects"]]
    for e in doc["effects"]:
        assert {"effect", "share_of_excess", "heldout_gap_after"} <= set(e)
    b = doc["baseline"]
    assert {"at_bounds", "ill_conditioned", "gap_fit_runs"} <= set(b)
    assert doc["verdict"] in ("explained", "unexplained", "no_significant_gap")
    assert {e["effect"] for e in doc["ranking"]} == set(E.NAMES)
    for e in doc["ranking"]:
        assert {"effect", "score", "heldout_gap_before", "heldout_gap_after"} <= set(e)
        assert math.isfinite(e["score"])
    assert (out / "report.md").is_file() and (out / "diagnosis.json").is_file()
    assert json.loads((out / "diagnosis.json").read_text())["verdict"] == doc["verdict"]
    assert "figures" in doc and all((out / f).is_file() for f in doc["figures"])
    text = (out / "report.md").read_text()
    assert "## Where" in text and "## Which" in text and "## How far" in text
    # the report folder is never overwritten without being asked
    rc = main(["diagnose", "--config", str(cfg_path), "--out", str(out), "--quiet"])
    assert rc == 2
    assert "exists and is not empty" in capsys.readouterr().err


def _one_error(capsys, argv):
    rc = main(argv)
    err = capsys.readouterr().err
    assert rc == 2
    assert "Traceback" not in err
    lines = [line for line in err.splitlines() if line.startswith("error:")]
    assert len(lines) == 1, err
    return lines[0]


def test_bad_input_paths_exit_2_with_one_line(null_case, tmp_path, capsys):
    cfg_path, data = null_case
    line = _one_error(capsys, ["diagnose", "--config", str(cfg_path), "--data",
                               str(tmp_path / "missing")])
    assert "missing" in line and "dataset not found" in line
    line = _one_error(capsys, ["diagnose", "--config", str(tmp_path / "nope.yaml")])
    assert "config file not found" in line
    line = _one_error(capsys, ["diagnose", "--config", str(cfg_path), "--fitted",
                               str(tmp_path / "fitted.json")])
    assert "fitted.json" in line
    line = _one_error(capsys, ["diagnose", "--config", str(cfg_path), "--only", "air_drag"])
    assert "--only" in line and "air_drag" in line
    for empty in ("", " , "):  # not read as "every candidate"
        line = _one_error(capsys, ["diagnose", "--config", str(cfg_path), "--only", empty])
        assert line.startswith("error: --only: names no candidate") and "link_mode" in line
    line = _one_error(capsys, ["diagnose", "--bogus"])
    assert "unrecognized arguments" in line
    bad = yaml.safe_load(Path(cfg_path).read_text())
    bad["diagnose"]["explained_fraction"] = 1.5
    p = tmp_path / "bad.yaml"
    p.write_text(yaml.safe_dump(bad))
    line = _one_error(capsys, ["diagnose", "--config", str(p)])
    assert "diagnose.explained_fraction" in line and "1.5" in line
    bad = copy.deepcopy(bad)
    bad["diagnose"] = {"alpah": 0.01}
    p.write_text(yaml.safe_dump(bad))
    line = _one_error(capsys, ["diagnose", "--config", str(p)])
    assert "diagnose.alpah" in line


def test_fitted_json_errors(null_case, tmp_path):
    cfg_path, _ = null_case
    spec = parse_fit_spec(pj.load_config(cfg_path))
    f = tmp_path / "fitted.json"
    f.write_text("{not json")
    with pytest.raises(pj.InputError, match="not valid JSON"):
        fitted_values(str(f), spec)
    f.write_text(json.dumps({"parameters": {"K_h": {"value": 9580.0}}}))
    with pytest.raises(pj.InputError, match="no value for head.B_h"):
        fitted_values(str(f), spec)
    vals = {k: {"key": k, "value": spec.start[k]} for k in spec.parameters}
    vals["head.K_h"]["value"] = 1e9
    f.write_text(json.dumps({"parameters": vals}))
    with pytest.raises(pj.InputError, match="outside the config's bounds"):
        fitted_values(str(f), spec)
    f.write_bytes(b"\x89PNG\r\n\x1a\n\x00")  # a figure of the results folder
    with pytest.raises(pj.InputError, match="not a text file"):
        fitted_values(str(f), spec)
    # a damaged entry's key is not a string: the entry's own name is taken
    vals = {short_name(k): {"key": [k], "value": spec.start[k]} for k in spec.parameters}
    f.write_text(json.dumps({"parameters": vals, "runs": [{"id": ["r1"]}]}))
    assert fitted_values(str(f), spec) == spec.start
    from fit.diagnose.baseline import fitted_elsewhere

    ds = pj.load_dataset(spec.dataset)
    f.write_text(json.dumps({"parameters": vals, "dataset": {"name": ds.name},
                             "runs": [{"id": ["r1"], "frequency_hz": [5.0]}]}))
    assert "other runs" in fitted_elsewhere(str(f), ds)


def test_statistics_helpers():
    # chi2 tails: exact for 1 and 2 dof, Wilson-Hilferty beyond
    assert chi2_sf(3.841458820694124, 1) == pytest.approx(0.05, rel=1e-9)
    assert chi2_sf(5.991464547107979, 2) == pytest.approx(0.05, rel=1e-9)
    assert chi2_sf(18.307038053275146, 10) == pytest.approx(0.05, abs=1e-3)
    assert chi2_1_isf(0.05) == pytest.approx(3.841458820694124, rel=1e-9)
    rng = np.random.default_rng(0)
    x = rng.normal(0, 2.0, 4000)
    t = np.arange(4000) / 500.0
    assert noise_sigma(x + 0.01 * np.sin(2 * np.pi * 3 * t), 3) == pytest.approx(2.0, rel=0.05)
    q = [chi2_sf(ljung_box(rng.normal(size=200), 10), 10) for _ in range(200)]
    assert 0.005 < np.mean(np.asarray(q) < 0.05) < 0.12  # about 5 % rejections when white


def test_verdict_rule():
    link = {"effect": "link_mode", "refitted": True, "valid": True, "margin_ok": True,
            "penalised_improvement": 900.0, "explained_fraction": 0.95}
    weak = dict(link, effect="ram_delay", penalised_improvement=50.0, explained_fraction=0.5)
    invalid = dict(link, effect="head_mode", valid=False, penalised_improvement=5000.0)
    ranking = [weak, invalid, link]
    # one step of the sequential selection: the valid refit with the largest penalised
    # improvement, if it clears the noise margin
    assert select_effect(ranking) is link
    assert select_effect([weak, invalid]) is weak
    assert select_effect([invalid, dict(link, margin_ok=False)]) is None
    assert select_effect([dict(link, penalised_improvement=-1.0)]) is None
    assert select_effect([dict(link, refitted=False)]) is None
    # nothing flagged: no refit needed
    assert decide(True, False, False, False, [], 0.9) == ("no_significant_gap", [])
    # flagged by the scores or by the noise tests, but the held-out runs do not confirm it
    assert decide(True, True, True, False, [link], 0.9) == ("no_significant_gap", [])
    assert decide(False, False, True, False, [link], 0.9) == ("no_significant_gap", [])
    # confirmed: the combination of the effects added one after another decides
    assert decide(False, True, True, True, [link], 0.9) == ("explained", ["link_mode"])
    assert decide(False, True, True, True, [link], 0.96) == ("unexplained", [])
    first = dict(link, explained_fraction=0.88)
    second = dict(weak, effect="stop_element", explained_fraction=0.97)
    assert decide(False, True, True, True, [first], 0.9) == ("unexplained", [])
    assert decide(False, True, True, True, [first, second], 0.9) == (
        "explained", ["link_mode", "stop_element"])
    assert decide(False, True, True, True, [], 0.9) == ("unexplained", [])
    # noise tests failed and nothing could be judged on held-out runs
    assert decide(False, False, False, False, [], 0.9) == ("unexplained", [])


def test_step_entry_shares_and_margin():
    """A step's entry: share of the baseline's excess it removes, the combination's
    explained fraction, penalised improvement against the model before it, and the margin
    against the noise floor."""
    from types import SimpleNamespace as NS

    cand = E.Candidate("ram_delay", "t", "p", E.Leaf("effects[{i}].x", "d", "s", 0.0, 1e-3,
                                                          1.0, True))
    col = {"score": 50.0, "p_value": 1e-9, "significant": True, "critical": 10.0,
           "admissible": True, "grid_value": None, "one_step_value": 0.1}
    W = NS(n_windows=2, run_ids=("a",), run=np.zeros(2, int), target=np.ones((2, 2, 5)))
    key = "effects[0].x"
    before = NS(rss=300.0, gap=0.3)
    prev = NS(rss=150.0, gap=0.2)
    o = NS(rss=110.0, gap=0.1, n=1000, params={key: 0.5}, keymap={
        "ram_delay": (((cand.amplitude, key),), None)}, by_band={}, V=None)
    spec = NS(parameters=())
    opts = DiagnoseOptions(step_margin=0.1, min_effect_share=0.01)
    kw = dict(prev=prev, before=before, noise_rss=100.0, W_test=W, freqs={"a": 5.0}, spec=spec)
    e = _entry([cand], cand, col, o, **kw, opts=opts)
    assert e["explained_fraction"] == pytest.approx((200 - 10) / 200)
    assert e["share_of_excess"] == pytest.approx((50 - 10) / 200)
    assert e["penalised_improvement"] == pytest.approx(1000 * math.log(150 / 110)
                                                       - math.log(1000))
    assert e["margin_ok"] and e["valid"]
    # a drop below a tenth of the noise power is no evidence
    o2 = NS(**{**vars(o), "rss": 145.0})
    assert not _entry([cand], cand, col, o2, **kw, opts=opts)["margin_ok"]
    # nor is a sliver of the baseline's excess: here the step removes 40 / 200 = 20 %
    share = dataclasses.replace(opts, min_effect_share=0.25)
    assert not _entry([cand], cand, col, o, **kw, opts=share)["margin_ok"]


def test_a_blown_up_score_column_is_no_evidence():
    """A column whose tangent solve overflowed (huge, infinite or undefined entries) scores
    0 and is not significant, instead of an overflowing or NaN score that would be refitted
    first; the finite columns beside it score as they do alone."""
    model = pj.load_config("bs129.yaml").model
    cand = E.by_name(E.catalogue(model, height=2.0, grid=(9.0,)), "ram_delay")
    rng = np.random.default_rng(3)
    rt = rng.normal(size=(4, 50))
    good = rt + 0.3 * rng.normal(size=rt.shape)  # a column that explains part of rt
    blown = [good * 1e200, np.full_like(good, np.inf), np.where(good > 0, np.nan, good)]
    Et = np.stack([good, *blown], axis=-1)
    with np.errstate(all="raise"):
        cols, _ = column_stats(rt, Et, 150, [(cand, None)] * 4, 0.01)
    alone, _ = column_stats(rt, good[..., None], 150, [(cand, None)], 0.01)
    assert cols[0]["finite"] and cols[0]["significant"]
    assert cols[0]["score"] == pytest.approx(alone[0]["score"], rel=1e-12)
    assert cols[0]["score"] > 100
    for c in cols[1:]:
        assert not c["finite"] and c["score"] == 0.0 and not c["significant"]
        assert c["one_step_value"] == cand.amplitude.physical(cand.amplitude.off)


def test_a_mode_refitted_to_no_damping_is_not_credited():
    """A mode whose damping ratio ends at its lower bound is a resonator tuned onto some
    narrow residual, not a structure's mode: its refit is invalid, whatever it removed. A
    damped mode with the same mass and frequency stays valid."""
    from types import SimpleNamespace as NS

    from fit.diagnose.refit import refit_validity

    model = pj.load_config("bs129.yaml").model
    for name in ("link_mode", "head_mode", "bar_flex"):
        cand = E.by_name(E.catalogue(model, height=2.0, grid=(9.0,)), name)
        zeta = cand.extra[-1]
        leaves = tuple((lf, f"k{j}") for j, lf in enumerate((cand.amplitude, *cand.extra)))

        def outcome(z):
            params = {f"k{j}": lf.off or 0.2 for j, (lf, _) in enumerate(leaves)}
            return NS(keymap={name: (leaves, None)}, params={**params, leaves[-1][1]: z})

        assert refit_validity(cand, outcome(0.03), None, None) is None
        assert refit_validity(cand, outcome(zeta.hi), None, None) is None
        why = refit_validity(cand, outcome(1.04 * zeta.lo), None, None)
        assert why is not None and zeta.name in why and "lower bound" in why


def test_a_chosen_refit_stopped_at_the_cap_is_continued_before_the_next_step(monkeypatch):
    """The model chosen at a step whose refit stopped at `refit_iterations` is refitted once
    more from where it stopped; the next step starts from the continued fit, and what the
    continuation removed goes to the step's effects in proportion to their shares (the
    explained fraction stays cumulative). A refit that stopped short of the cap is left."""
    from types import SimpleNamespace as NS

    V = importlib.import_module("fit.diagnose.verdict")

    opts = DiagnoseOptions(refit_iterations=10)
    before = NS(rss=300.0)  # noise 100: the baseline's excess is 200
    o = NS(rss=180.0, iterations=10, gap=0.5, params={}, keymap={})
    cont = NS(rss=140.0, iterations=6, gap=0.4, params={}, keymap={})
    calls = []

    def fake_refit_all(jobs, ctx, log):
        calls.append(jobs)
        return {jobs[0][0]: cont}

    monkeypatch.setattr(V, "refit_all", fake_refit_all)
    monkeypatch.setattr(V, "_invalid", lambda *a: None)
    monkeypatch.setattr(V, "part_from_outcome", lambda p, c: ("from", c))
    ctx = {"opts": opts, "spec": NS(parameters=()), "W_test": None, "freqs": None}
    parts = [NS(cand=NS(name="a")), NS(cand=NS(name="b"))]

    def effects():  # a pair added at step 2 after one effect at step 1
        return [{"step": 1, "share_of_excess": 0.2, "explained_fraction": 0.2},
                {"step": 2, "share_of_excess": 0.1, "explained_fraction": 0.3},
                {"step": 2, "share_of_excess": 0.3, "explained_fraction": 0.6}]

    eff = effects()
    got, new_parts = V._converged(o, parts, eff, ctx, [], before, 100.0, lambda m: None)
    assert got is cont and new_parts == [("from", cont)] * 2
    assert calls[0][0][1] is parts  # the same effects, continued
    gain = (80.0 - 40.0) / 200.0  # 0.2 of the baseline's excess
    assert eff[0] == effects()[0]  # an earlier step's entry is untouched
    assert eff[1]["share_of_excess"] == pytest.approx(0.1 + gain / 4)
    assert eff[2]["share_of_excess"] == pytest.approx(0.3 + 3 * gain / 4)
    assert eff[2]["explained_fraction"] == pytest.approx(0.6 + gain)
    assert eff[2]["heldout_gap_after"] == 0.4 and eff[2]["continued_iterations"] == 6
    # stopped short of the cap: nothing is refitted
    calls.clear()
    short = NS(**{**vars(o), "iterations": 9})
    assert V._converged(short, parts, effects(), ctx, [], before, 100.0, print)[0] is short
    assert not calls
    # a continuation that leaves an effect invalid is not kept
    monkeypatch.setattr(V, "_invalid", lambda *a: "m ended at its bound")
    eff = effects()
    assert V._converged(o, parts, eff, ctx, [], before, 100.0, lambda m: None)[0] is o
    assert eff == effects()


def test_an_effect_the_later_ones_made_redundant_is_left_out(monkeypatch):
    """Each chosen effect is refitted out of the final model; one that no longer earns its
    place beside the others (the test that admitted it) is left out, the weakest first, and
    the rest tested again; the shares left are scaled to what the final model explains."""
    from types import SimpleNamespace as NS

    P = importlib.import_module("fit.diagnose.pruning")
    opts = DiagnoseOptions()
    noise, n = 100.0, 1000
    before = NS(rss=300.0)  # the baseline's excess: 200

    def out(rss, gap):
        return NS(rss=rss, n=n, gap=gap, params={}, keymap={})

    final = out(110.0, 0.011)
    # without a: much worse; without b: as good (b stood in for what c does); without c: worse
    without = {"a": out(200.0, 0.03), "b": out(110.5, 0.0111), "c": out(150.0, 0.02)}
    after_b = {"a": out(205.0, 0.031), "c": out(160.0, 0.021)}
    calls = []

    def fake_refit_all(jobs, ctx, log):
        calls.append([name for name, _, _ in jobs])
        table = without if len(jobs) == 3 else after_b
        return {name: table[name.removeprefix("without ")] for name, _, _ in jobs}

    monkeypatch.setattr(P, "refit_all", fake_refit_all)
    monkeypatch.setattr(P, "_invalid", lambda *a: None)
    monkeypatch.setattr(P, "part_from_outcome", lambda p, o: p)
    cand = {k: NS(name=k, extra=(), state_nuisance=0) for k in "abc"}
    parts = [NS(cand=cand[k]) for k in "abc"]
    ctx = {"opts": opts, "spec": NS(parameters=()), "W_test": NS(n_windows=6), "freqs": None}
    effects = [{"effect": "a", "step": 1, "share_of_excess": 0.5, "joint_with": "b",
                "fitted": {}, "heldout_gap_after": 0.05},
               {"effect": "b", "step": 1, "share_of_excess": 0.2, "joint_with": "a",
                "fitted": {}, "heldout_gap_after": 0.05},
               {"effect": "c", "step": 2, "share_of_excess": 0.25, "joint_with": None,
                "fitted": {}, "heldout_gap_after": 0.011}]
    got, kept, fin, left = P.pruned(effects, parts, final, ctx, [], before, noise,
                                    lambda m: None)
    assert calls == [["without a", "without b", "without c"], ["without a", "without c"]]
    assert [e["effect"] for e in got] == ["a", "c"] and fin is without["b"]
    assert [p.cand.name for p in kept] == ["a", "c"]
    assert left == [{"effect": "b", "step": 1, "evidence": pytest.approx(
        n * math.log(110.5 / 110.0) - math.log(n)), "heldout_gap_without": 0.0111,
        "share_of_excess": 0.2}]
    total = (200.0 - 10.5) / 200.0
    assert got[0]["share_of_excess"] == pytest.approx(total * 0.5 / 0.75)
    assert got[1]["explained_fraction"] == pytest.approx(total)
    assert got[0]["joint_with"] is None and got[1]["heldout_gap_after"] == 0.0111
    assert got[0]["heldout_gap_after"] is None  # measured with b in the model
    # one effect: nothing to test
    calls.clear()
    one = P.pruned(effects[:1], parts[:1], final, ctx, [], before, noise, lambda m: None)
    assert one == (effects[:1], parts[:1], final, []) and not calls


def test_a_refit_invalid_only_beside_an_effect_left_out_is_judged_again(monkeypatch):
    """Step 2 chose a sensor lag where the ram delay's refit, better, was invalid only
    because the head mode chosen at step 1 (left out since) fitted an initial deflection;
    the ram delay is refitted in the lag's place in the final model and replaces it where
    the held-out runs prefer it by more than alias_evidence."""
    from types import SimpleNamespace as NS

    P = importlib.import_module("fit.diagnose.pruning")
    opts = DiagnoseOptions()
    n, noise = 1000, 100.0
    before = NS(rss=300.0)
    final = NS(rss=112.0, n=n, gap=0.0092, params={}, keymap={})
    swapped = NS(rss=108.0, n=n, gap=0.0086, params={}, keymap={})
    seen = []

    def fake_refit_all(jobs, ctx, log):
        seen.extend(name for name, _, _ in jobs)
        return {name: swapped for name, _, _ in jobs}

    monkeypatch.setattr(P, "refit_all", fake_refit_all)
    monkeypatch.setattr(P, "_invalid", lambda *a: None)
    monkeypatch.setattr(P, "part_from_outcome", lambda p, o: p)
    cands = [NS(name=k, extra=(), state_nuisance=0) for k in
             ("link_mode", "sensor_lag_both", "ram_delay", "time_base")]
    monkeypatch.setattr(P._effects, "by_name", lambda cs, k: next(c for c in cs if c.name == k))
    parts = [NS(cand=cands[0]), NS(cand=cands[1])]
    ctx = {"opts": opts, "spec": NS(parameters=()), "W_test": NS(n_windows=6), "freqs": None}
    effects = [
        {"effect": "link_mode", "step": 1, "share_of_excess": 0.35, "explained_fraction": 0.35,
         "joint_with": None, "replaces": [], "heldout_gap_after": None, "fitted": {}},
        {"effect": "sensor_lag_both", "step": 2, "share_of_excess": 0.6,
         "explained_fraction": 0.95, "joint_with": None, "replaces": [],
         "heldout_gap_after": 0.0092, "fitted": {}, "title": "lag", "score": 5.0,
         "penalised_improvement": 4020.0},
    ]
    step2 = [
        {"effect": "sensor_lag_both", "refitted": True, "valid": True,
         "penalised_improvement": 4020.0},
        {"effect": "ram_delay", "refitted": True, "valid": False, "title": "ram delay",
         "score": 4.0, "penalised_improvement": 4215.0},
        {"effect": "time_base", "refitted": True, "valid": False,  # far worse: not retried
         "penalised_improvement": 1316.0},
    ]
    steps, outs = [[], step2], [{}, {"ram_delay": NS(), "time_base": NS()}]
    left = [{"effect": "head_mode", "step": 1}]
    got, fin = P.rejudged(effects, parts, final, steps, outs, left, ctx, cands, before,
                          noise, lambda m: None)
    assert seen == ["ram_delay for sensor_lag_both"] and fin is swapped
    assert [e["effect"] for e in got] == ["link_mode", "ram_delay"]
    assert got[1]["replaces"] == ["sensor_lag_both"] and got[1]["heldout_gap_after"] == 0.0086
    assert got[1]["share_of_excess"] == pytest.approx(0.6 + 4.0 / 200.0)
    assert got[1]["explained_fraction"] == pytest.approx(0.35 + 0.6 + 0.02)
    # not preferred by more than alias_evidence: the chosen one stays
    seen.clear()
    swapped.rss = 111.9
    got, fin = P.rejudged(effects, parts, final, steps, outs, left, ctx, cands, before,
                          noise, lambda m: None)
    assert seen and got is effects and fin is final


def test_pairs_never_join_two_laws_of_one_friction():
    model = pj.load_config("bs129.yaml").model
    cands = {c.name: c for c in E.catalogue(model, height=2.0, grid=(9.0,))}
    lead = [(cands[n], j) for j, n in
            enumerate(("head_stiction", "impact_damping", "head_friction", "frame_stiction"))]
    got = [(a[0].name, b[0].name) for a, b in lead_pairs(lead)]
    assert got == [
        ("head_stiction", "impact_damping"), ("head_stiction", "frame_stiction"),
        ("impact_damping", "head_friction"), ("impact_damping", "frame_stiction"),
        ("head_friction", "frame_stiction"),
    ]
    assert E.same_effect("frame_stiction", "frame_friction")
    assert not E.same_effect("frame_stiction", "head_friction")


def test_a_candidate_that_does_worse_alone_is_paired_with_the_lead(monkeypatch):
    """A significant candidate refitted beyond the pairs' lead whose own refit did not earn
    its place (penalised improvement <= 0: a ram delay beside a link mode, each dragging
    the baseline to stand in for the other) is also refitted with each leading candidate;
    one that improved alone, beyond the lead, is not."""
    from types import SimpleNamespace as NS

    V = importlib.import_module("fit.diagnose.verdict")
    model = pj.load_config("bs129.yaml").model
    cands = {c.name: c for c in E.catalogue(model, height=2.0, grid=(9.0,))}
    names = ("link_mode", "sensor_lag_head", "head_mode", "ram_delay", "impact_damping")
    todo = [(cands[n], {"effect": n, "column": j}) for j, n in enumerate(names)]
    gains = {"link_mode": 1489.0, "sensor_lag_head": 3135.0, "head_mode": 1722.0,
             "ram_delay": -109.0, "impact_damping": 40.0}
    ranking = [{"effect": n, "refitted": True, "penalised_improvement": g}
               for n, g in gains.items()]
    jobs_seen = []
    monkeypatch.setattr(V, "refit_all", lambda jobs, ctx, log: jobs_seen.extend(jobs) or {})
    monkeypatch.setattr(V, "part_from_column", lambda c, col: c.name)
    ctx = {"opts": DiagnoseOptions(), "W_test": None, "freqs": None}
    before, prev = NS(rss=300.0), NS(rss=300.0)
    best = {"explained_fraction": 0.88}
    V._pairs(best, todo[:4], todo, ranking, [], {}, {}, ctx, [], prev, before, 100.0,
             lambda m: None)
    got = [name for name, _, _ in jobs_seen]
    assert got == [
        "link_mode+sensor_lag_head", "link_mode+head_mode", "sensor_lag_head+head_mode",
        "link_mode+ram_delay", "sensor_lag_head+ram_delay", "head_mode+ram_delay",
    ]
    # without a partner, the lead's pairs alone
    jobs_seen.clear()
    ranking[3]["penalised_improvement"] = 12.0
    V._pairs(best, todo[:4], todo, ranking, [], {}, {}, ctx, [], prev, before, 100.0,
             lambda m: None)
    assert [name for name, _, _ in jobs_seen] == got[:3]


def test_pair_entry_needs_each_member_beside_the_other():
    """Two effects refitted together: the pair counts only where it beats the model before
    it and each member's own refit, each time by the noise margin and with a positive
    penalised improvement for the other member's parameters; it may do so where each alone
    made the held-out fit worse."""
    from types import SimpleNamespace as NS

    from fit.diagnose.verdict import pair_entry, select_effect

    def cand(name):
        return E.Candidate(name, "t", "p", E.Leaf("effects[{i}].x", "d", "s", 0.0, 1e-3, 1.0,
                                                  True))

    a, b = cand("ram_delay"), cand("time_base")
    W = NS(n_windows=2, run_ids=("a",), run=np.zeros(2, int), target=np.ones((2, 2, 5)))
    before = prev = NS(rss=300.0, gap=0.3)
    keymap = {"ram_delay": (((a.amplitude, "effects[0].x"),), None),
              "time_base": (((b.amplitude, "effects[1].x"),), None)}
    o = NS(rss=110.0, gap=0.1, n=1000, params={"effects[0].x": 0.5, "effects[1].x": 0.5},
           keymap=keymap, V=None)
    worse = {"ram_delay": NS(rss=320.0), "time_base": NS(rss=340.0)}  # each alone: worse
    kw = dict(prev=prev, before=before, noise_rss=100.0, W_test=W, freqs={"a": 5.0},
              opts=DiagnoseOptions())
    e = pair_entry(["ram_delay", "time_base"], [a, b], o, worse, **kw)
    assert e["effect"] == "ram_delay+time_base" and e["members"] == ["ram_delay", "time_base"]
    assert e["explained_fraction"] == pytest.approx((200 - 10) / 200)
    assert e["penalised_improvement"] == pytest.approx(1000 * math.log(300 / 110)
                                                       - 2 * math.log(1000))
    assert e["margin_ok"] and e["valid"] and select_effect([e]) is e
    # one member's own refit already as good as the pair: the other adds nothing
    as_good = dict(worse, time_base=NS(rss=112.0))
    assert not pair_entry(["ram_delay", "time_base"], [a, b], o, as_good, **kw)["margin_ok"]
    # a failed own refit is judged against the model before the pair
    e3 = pair_entry(["ram_delay", "time_base"], [a, b], o, {"ram_delay": NS(rss=320.0)}, **kw)
    assert e3["margin_ok"]
    # chosen: both effects, the first with its own refit's (negative) share, the shares
    # adding up to the pair's explained fraction
    from fit.diagnose.verdict import _pair_effects

    def entry(name, pi, rss):
        return {"effect": name, "title": "t", "score": 9.0, "refitted": True,
                "penalised_improvement": pi, "share_of_excess": (300 - rss) / 200,
                "explained_fraction": (300 - rss) / 200}

    ranking = [entry("ram_delay", -5.0, 320.0), entry("time_base", -9.0, 340.0)]
    own = {"ram_delay": NS(gap=0.35, keymap={"ram_delay": keymap["ram_delay"]},
                           params=o.params), "time_base": NS(gap=0.4, keymap={}, params={})}
    docs = _pair_effects(e, ranking, own, o, 0)
    assert [d["effect"] for d in docs] == ["ram_delay", "time_base"]
    assert [d["joint_with"] for d in docs] == ["time_base", "ram_delay"]
    assert docs[0]["share_of_excess"] == pytest.approx(-0.1)
    assert docs[0]["heldout_gap_after"] == 0.35 and docs[1]["heldout_gap_after"] == 0.1
    assert sum(d["share_of_excess"] for d in docs) == pytest.approx(e["explained_fraction"])
    assert docs[1]["explained_fraction"] == e["explained_fraction"]


def test_unexplained_verdict_says_how_far_the_best_refit_got():
    from fit.diagnose.report import verdict_text

    def doc(ranking):
        return {"verdict": "unexplained", "chosen": [], "ranking": ranking,
                "thresholds": {"explained_fraction": 0.9}}

    refits = [
        {"effect": "ram_delay", "refitted": True, "valid": True, "explained_fraction": 0.07},
        {"effect": "link_mode", "refitted": True, "valid": True, "explained_fraction": 0.876},
        {"effect": "head_mode", "refitted": True, "valid": False, "explained_fraction": 0.95},
        {"effect": "stop_element", "refitted": False, "valid": None},
    ]
    text = verdict_text(doc(refits))
    assert "the best, link_mode, removes 88 % of the excess held-out power (90 % needed)" in text
    bare = verdict_text(doc(refits[2:]))  # no valid refit removed anything
    assert bare == "there is a gap that no catalogued effect accounts for"


@pytest.mark.slow
def test_planted_effect_is_explained_end_to_end(planted_case):
    cfg_path, _ = planted_case
    doc = _run_diagnose(cfg_path)
    assert doc["verdict"] == "explained" and doc["chosen"] == ["link_mode"]
    assert doc["heldout_gap_after"] < 0.6 * doc["heldout_gap_before"]
    top = doc["ranking"][0]
    assert top["effect"] == "link_mode" and top["explained_fraction"] >= 0.9
    assert top["fitted"]["m_l"]["value"] == pytest.approx(3.0, rel=0.3)
    assert top["fitted"]["f_l"]["value"] == pytest.approx(14.0, rel=0.1)


@pytest.mark.slow  # about 40 s each on 2 cores
@pytest.mark.parametrize("height, amplitude", [(1.2, 0.003), (2.6, 0.0008)])
def test_any_height_and_amplitude(tmp_path, height, amplitude):
    """Nothing assumes 2.0 m or a given amplitude: at 1.2 m with 3 mm and at 2.6 m with
    0.8 mm, the baseline fits, the noise model recovers the sensors' noise and a planted link
    mode scores first (the catalogue's mass bounds and the bar's static load follow the
    dataset's height)."""
    data = _dataset(tmp_path / "data", effects=(E.LinkMode(3.0, 14.0, 0.05),), seed=4,
                    height=height, amplitude=amplitude)
    doc = _run_diagnose(_config(tmp_path, data), refit=False)
    top = doc["ranking"][0]
    assert top["effect"] == "link_mode" and top["significant"]
    assert 10.0 <= top["best_grid_hz"] <= 20.0
    for e in doc["gap_map"]:
        assert e["noise_m"]["sensor"] == pytest.approx(NOISE_M, rel=0.3)
    model = pj.load_config("bs129.yaml").model
    cands = E.catalogue(model, height=height, grid=(9.0, 14.0))
    ref = E.catalogue(model, height=2.0, grid=(9.0, 14.0))
    assert E.by_name(cands, "link_mode").amplitude.hi != E.by_name(ref, "link_mode").amplitude.hi
    assert E.by_name(cands, "bar_flex").bank().height == height


def test_baseline_at_its_bounds_goes_on_and_says_so(tmp_path):
    """A lumped model that cannot reach the data (here: K_f bounded away from the truth)
    ends at a bound; the diagnosis goes on from there and its verdict says so first."""
    import equinox as eqx

    from fit.diagnose.report import verdict_text

    model = eqx.tree_at(lambda m: m.rig.Kf, pj.load_config("bs129.yaml").model, 35000.0)
    data = _dataset(tmp_path / "data", seed=5, model=model)
    cfg = _config(tmp_path, data)
    doc = yaml.safe_load(cfg.read_text())
    doc["fit"]["parameters"]["rig.K_f"] = {"bounds": [55000.0, 70000.0]}
    cfg.write_text(yaml.safe_dump(doc, sort_keys=False))
    out = _run_diagnose(cfg, refit=False)
    b = out["baseline"]
    assert "K_f" in b["at_bounds"] and b["gap_fit_runs"] > 0
    assert out["verdict"] == "unexplained"
    text = verdict_text(out)
    assert text.startswith("the baseline fit ended at the bounds of") and "K_f" in text
    assert f"the lumped model misses the fit band by {b['gap_fit_runs']:.3f}" in text


@pytest.mark.slow
def test_sequential_selection_finds_a_planted_pair(tmp_path):
    """A link mode and a ram delay planted together: the first step takes one, the score
    test at the augmented model finds the other, the joint refit confirms it on the held-out
    runs, and the combination explains the gap; each step's share and gap are reported."""
    effects = (E.LinkMode(3.0, 14.0, 0.05), E.RamDelay(E.DELAY_OFFSET_S + 0.002))
    data = _dataset(tmp_path / "data", effects=effects, seed=6)
    doc = _run_diagnose(_config(tmp_path, data))
    names = [e["effect"] for e in doc["effects"]]
    assert set(names[:2]) == {"link_mode", "ram_delay"}, names
    assert doc["verdict"] == "explained" and doc["chosen"] == names
    gaps = [doc["heldout_gap_before"]] + [e["heldout_gap_after"] for e in doc["effects"]]
    assert all(b > a for b, a in zip(gaps, gaps[1:]))
    assert doc["heldout_gap_after"] == gaps[-1]
    shares = [e["share_of_excess"] for e in doc["effects"]]
    assert sum(shares) == pytest.approx(doc["effects"][-1]["explained_fraction"])
    assert doc["effects"][-1]["explained_fraction"] >= 0.9
    fitted = doc["effects"][-1]["fitted"]
    assert fitted["ram_delay"]["delay"]["value"] == pytest.approx(0.002, rel=0.25)
    assert fitted["link_mode"]["f_l"]["value"] == pytest.approx(14.0, rel=0.1)


@pytest.mark.slow
def test_a_missing_effect_is_found_behind_drifting_sensors(tmp_path):
    """Head-suspension friction (20 N) in records whose sensors drift. The offsets read from
    the baseline's residual hold the missing friction's mean shift; with them taken out of
    the data and the refits comparing the windows as they are, no candidate could win that
    part back (on rigsim's head_friction-8 behind its first recorder: `unexplained`, head
    stiction, a head mode, a stop, impact damping and link mode named one after another).
    Every model is now compared up to a constant per window and channel."""
    import equinox as eqx

    model = eqx.tree_at(lambda m: m.head.Bhc, pj.load_config("bs129.yaml").model, 20.0)
    data = _dataset(tmp_path / "data", seed=9, model=model, duration=4.4, drift_m=4e-5)
    doc = _run_diagnose(_config(tmp_path, data))
    assert doc["noise"]["records_drift"]  # the records drift: the precondition
    assert doc["verdict"] == "explained", doc["effects"]
    assert len(doc["chosen"]) == 1 and doc["chosen"][0] in ("head_friction", "head_stiction"), \
        doc["chosen"]  # before: the friction's share 0.86, and a second effect beside it
    assert doc["effects"][0]["share_of_excess"] >= 0.9


@pytest.mark.slow
def test_common_sensor_lag_is_refitted_beside_the_ram_delay(tmp_path):
    """A 4 ms lag on both response sensors: the score test ranks it below a ram delay (one
    first-order column), so it is refitted as the delay's twin; the held-out runs then either
    prefer the lag or report the two as aliases with their measured evidence."""
    lag = E.SensorLag(0.004, ("frame_m", "head_rel_m"))
    data = _dataset(tmp_path / "data", effects=(lag,), seed=7)
    doc = _run_diagnose(_config(tmp_path, data))
    refitted = {e["effect"] for e in doc["steps"][0] if e["refitted"]}
    assert {"sensor_lag_both", "ram_delay"} <= refitted, refitted
    first = doc["effects"][0]
    named = [first["effect"], *(a["effect"] for a in first["aliases"])]
    assert "sensor_lag_both" in named, doc["effects"]
    for a in first["aliases"]:
        assert 0 <= a["evidence"] < 10 and a["cosine"] >= 0.9


def test_a_value_inside_its_bounds_is_not_reported_at_a_bound():
    # exp(log(x)) does not give every x back exactly (9165.765385762397 comes back as
    # 9165.7653857624): an equality test against the clipped value called it "at a bound"
    from fit.diagnose.baseline import _inside, near_bound

    x = 9165.765385762397
    assert _inside(x, 1000.0, 1e5, 0.01) != x  # the round trip that misled the old test
    assert not near_bound(x, 1000.0, 1e5, 0.01)
    assert near_bound(1001.0, 1000.0, 1e5, 0.01) and near_bound(99_900.0, 1000.0, 1e5, 0.01)
    assert not near_bound(1100.0, 1000.0, 1e5, 0.01)


@pytest.mark.slow
def test_refits_in_threads_are_those_run_one_after_another(planted_case, monkeypatch):
    import importlib

    from fit._threads import thread_map

    refit = importlib.import_module("fit.diagnose.refit")  # refit_all's threads
    score = importlib.import_module("fit.diagnose.score")

    def steps(doc):
        return [(e["effect"], e.get("heldout_gap_after"), e.get("penalised_improvement"))
                for rk in doc["steps"] for e in rk]  # fmt: skip

    cfg_path, _ = planted_case
    threaded = _run_diagnose(cfg_path)
    for mod in (refit, score):
        monkeypatch.setattr(mod, "thread_map", lambda fn, xs: [fn(x) for x in xs])
    one_by_one = _run_diagnose(cfg_path)
    assert thread_map is not refit.thread_map
    assert steps(threaded) == steps(one_by_one)  # bit for bit
    assert threaded["scores"]["columns"] == one_by_one["scores"]["columns"]
    assert threaded["verdict"] == one_by_one["verdict"] == "explained"


def test_a_candidate_that_switches_a_chosen_effect_off_is_refitted_in_its_place(monkeypatch):
    """A step's refit that ends with an effect chosen before at its lower bound (the new
    candidate does its work, as a ram delay does a sensor lag's) is not credited; the
    candidate is refitted in that effect's place, judged against the model before it with
    the parameters it adds less those it removes, and, chosen, takes over the replaced
    effect's share. A swap that cannot beat the step's best addition is not refitted."""
    from types import SimpleNamespace as NS

    from fit.diagnose.refit import Part

    V = importlib.import_module("fit.diagnose.verdict")

    def cand(name):
        return E.Candidate(name, "t", "p", E.Leaf("effects[{i}].x", "d", "s", 0.0, 1e-4, 1.0,
                                                  True))

    mode, lag, delay = cand("link_mode"), cand("sensor_lag_head"), cand("ram_delay")
    W = NS(n_windows=2, run_ids=("a",), run=np.zeros(2, int), target=np.ones((2, 2, 5)))
    leaf = {n: (((c.amplitude, f"effects[{i}].x"),), None)
            for i, (n, c) in enumerate((("link_mode", mode), ("sensor_lag_head", lag),
                                        ("ram_delay", delay)))}
    # the ram delay's refit with the mode and the lag: the lag ends at its lower bound
    full = NS(rss=101.0, gap=0.1, n=1000, V=None, keymap=leaf,
              params={"effects[0].x": 0.5, "effects[1].x": 1e-4, "effects[2].x": 0.01})
    swapped = NS(rss=101.0, gap=0.1, n=1000, V=None,
                 keymap={k: leaf[k] for k in ("link_mode", "ram_delay")},
                 params={"effects[0].x": 0.5, "effects[2].x": 0.01})
    prev = NS(rss=150.0, gap=0.2)
    before = NS(rss=300.0, gap=0.3)  # noise 100: the baseline's excess is 200
    jobs_seen = []

    def fake_refit_all(jobs, ctx, log):
        jobs_seen.extend(jobs)
        return {j[0]: swapped for j in jobs}

    monkeypatch.setattr(V, "refit_all", fake_refit_all)
    monkeypatch.setattr(V, "part_from_outcome", lambda p, o: p)
    ctx = {"opts": DiagnoseOptions(), "spec": NS(parameters=()), "W_test": W,
           "freqs": {"a": 5.0}}
    parts = [Part(mode, ()), Part(lag, ())]
    entry = {"effect": "ram_delay", "title": "t", "score": 9.0, "refitted": True,
             "valid": False, "penalised_improvement": 1000 * math.log(150 / 101)
             - math.log(1000), "share_of_excess": 0.245, "explained_fraction": 0.995}
    kw = dict(ctx=ctx, cands=[mode, lag, delay], prev=prev, before=before, noise_rss=100.0,
              log=lambda m: None)
    swaps, out = V._swaps(None, [entry], {"ram_delay": full}, parts, **kw)
    assert [j[0] for j in jobs_seen] == ["ram_delay for sensor_lag_head"]
    assert [p.cand.name for p in jobs_seen[0][1]] == ["link_mode", "ram_delay"]
    (s,) = swaps
    assert s["members"] == ["ram_delay"] and s["replaces"] == ["sensor_lag_head"]
    assert s["penalised_parameters"] == 0
    assert s["penalised_improvement"] == pytest.approx(1000 * math.log(150 / 101))
    assert s["valid"] and s["margin_ok"] and V.select_effect(swaps) is s
    # chosen: the lag's share goes to the delay, the shares still sum to the fraction
    effects = [{"effect": "link_mode", "step": 1, "share_of_excess": 0.5,
                "joint_with": "sensor_lag_head"},
               {"effect": "sensor_lag_head", "step": 1, "share_of_excess": 0.25,
                "joint_with": "link_mode"}]
    docs = V._swap_effects(s, [entry], effects, out[s["effect"]], 1)
    assert [d["effect"] for d in docs] == ["link_mode", "ram_delay"]
    assert docs[0]["joint_with"] is None and docs[1]["replaces"] == ["sensor_lag_head"]
    assert docs[1]["step"] == 2
    assert sum(d["share_of_excess"] for d in docs) == pytest.approx(docs[1]["explained_fraction"])
    assert docs[1]["explained_fraction"] == pytest.approx((200 - 1) / 200)
    # a step whose best addition is far ahead: no swap is refitted
    jobs_seen.clear()
    best = {"penalised_improvement": 1e6}
    assert V._swaps(best, [entry], {"ram_delay": full}, parts, **kw) == ([], {})
    assert not jobs_seen
    # the candidate itself at a bound: not a swap
    own_bound = NS(**{**vars(full), "params": {**full.params, "effects[2].x": 1e-4}})
    assert V._swaps(None, [entry], {"ram_delay": own_bound}, parts, **kw) == ([], {})


def test_a_stiff_candidates_solve_gets_more_steps_and_its_failures_stay_its_own(monkeypatch):
    """A stiff candidate (`own_solve`) is solved with `STIFF_STEPS` times the windows' step
    budget; where its solve still does not finish in a window (the residual's did), its
    column is scored on the other windows, not the whole diagnosis ended."""
    import equinox as eqx

    S = importlib.import_module("fit.diagnose.score")

    class Prob(eqx.Module):
        base: tuple
        options: pj.SolverOptions = eqx.field(static=True)

    leaf = E.Leaf("effects[{i}].x", "x", "N", 0.0, 1e-3, 1.0, True)
    plain = E.Candidate("impact_damping", "t", "p", dataclasses.replace(leaf, key="head.B_imp"))
    stiff = E.Candidate("head_stiction", "t", "p", leaf, make=lambda x, _=None: None,
                        own_solve=True)
    monkeypatch.setattr(S, "fixed_model", lambda prob, u: (None, ()))
    monkeypatch.setattr(S, "_bank_setters", lambda group, model, eff: (group, ()))
    budgets = {}

    def fake_jacobians(prob, u, V, W, setters):
        budgets[setters[0].name] = prob.options.max_steps
        ok = np.array([True, setters[0].name != "head_stiction"])
        return (np.ones((2, 3)), np.ones((2, 3, 1)), np.ones((2, 3, 2)), np.ones((2, 3, 1)), ok)

    monkeypatch.setattr(S, "score_jacobians", fake_jacobians)
    W = dataclasses.make_dataclass("W", ["n_windows", "run_ids", "run"])(2, ("r0", "r1"),
                                                                        np.array([0, 1]))
    lines = []
    prob = Prob((None, ()), pj.SolverOptions(max_steps=1000))
    r, A, B, Ecols, ok, meta = S.score_candidates([plain, stiff], prob, None, None, W,
                                                  lines.append)
    assert budgets == {"impact_damping": 1000, "head_stiction": E.STIFF_STEPS * 1000}
    assert ok.all()  # the residual's own solve finished everywhere
    assert [m[0].name for m in meta] == ["impact_damping", "head_stiction"]
    np.testing.assert_array_equal(Ecols[:, :, 1], [[1, 1, 1], [0, 0, 0]])
    np.testing.assert_array_equal(Ecols[:, :, 0], np.ones((2, 3)))
    assert any("head_stiction: the solve did not finish in 1 windows (runs r1)" in m
               for m in lines)
