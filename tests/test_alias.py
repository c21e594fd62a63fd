"""fit.diagnose.alias (twins of a refitted candidate, aliases of a chosen effect) and
fit.diagnose.starts (several starts for a refit; the true stop's)."""

import dataclasses
from types import SimpleNamespace as NS

import numpy as np
import pytest

import pantojax as pj
from fit.diagnose import alias as A
from fit.diagnose import effects as E
from fit.diagnose import starts as S
from fit.diagnose.options import DiagnoseOptions


def _col(name, j, significant=True):
    return {"effect": name, "column": j, "significant": significant}


def test_twins_are_the_collinear_significant_candidates():
    rng = np.random.default_rng(0)
    base = rng.normal(size=(4, 50))
    cols = np.stack(
        [base, base + 1e-3 * rng.normal(size=base.shape), rng.normal(size=base.shape),
         -base + 1e-3 * rng.normal(size=base.shape), base],
        axis=-1,
    )  # (K=4, m=50, 5 columns): 1 and 3 parallel to 0 (3 with the opposite sign), 2 not
    ranked = [_col("ram_delay", 0), _col("other", 2), _col("lag", 1), _col("neg", 3),
              _col("weak", 4, significant=False)]  # fmt: skip
    picked = [ranked[0], ranked[1]]
    got = [c["effect"] for c in A.twins(ranked, cols, picked)]
    assert got == ["lag", "neg"]
    assert [c["effect"] for c in A.twins(ranked, cols, picked, limit=1)] == ["lag"]
    assert A.twins(ranked, cols, [ranked[1]]) == []


def _outcome(change, rss):
    t = np.linspace(0, 1, 40)
    base = np.sin(7 * t)
    return NS(model_ch={"frame_m": (base + change)[None], "head_rel_m": base[None] * 0.5},
              rss=rss)


def _entry(name, pi, **kw):
    return dict(effect=name, refitted=True, valid=True, margin_ok=True,
                penalised_improvement=pi, share_of_excess=0.5, fitted={}, **kw)


def test_aliases_need_both_the_evidence_and_the_same_prediction_change():
    t = np.linspace(0, 1, 40)
    d = 0.1 * np.cos(7 * t)
    W = NS(channels=("frame_m", "head_rel_m"), mask=np.ones((1, 2, 40)))
    prev = _outcome(0 * t, 10.0)
    outcomes = {
        "ram_delay": _outcome(d, 5.0),
        "sensor_lag_both": _outcome(1.02 * d + 1e-3 * t, 5.01),  # the same change
        "time_base": _outcome(d, 6.0),  # the same change, but clearly worse on the data
        "head_mode": _outcome(0.1 * np.sin(23 * t), 5.0),  # as good, another change
    }
    best = _entry("ram_delay", 500.0)
    ranking = [best, _entry("sensor_lag_both", 496.0), _entry("time_base", 480.0),
               _entry("head_mode", 499.0), _entry("link_mode", 499.5, )]  # fmt: skip
    ranking[-1]["valid"] = False
    got = A.aliases(best, ranking, outcomes, prev, W, np.ones(2), DiagnoseOptions())
    assert [a["effect"] for a in got] == ["sensor_lag_both"]
    assert got[0]["evidence"] == pytest.approx(4.0)
    assert got[0]["cosine"] > 0.99
    # a stricter evidence threshold keeps them apart
    opts = DiagnoseOptions(alias_evidence=3.0)
    assert A.aliases(best, ranking, outcomes, prev, W, np.ones(2), opts) == []
    text = A.alias_sentence({"effect": "ram_delay", "aliases": got})
    assert text.startswith("; the held-out data cannot tell ram_delay from sensor_lag_both")
    assert A.alias_sentence({"effect": "ram_delay", "aliases": []}) == ""


def test_verdict_names_the_aliases():
    from fit.diagnose.report import verdict_text

    al = [{"effect": "sensor_lag_both", "evidence": 2.5, "cosine": 0.998}]
    doc = {"verdict": "explained", "chosen": ["ram_delay"], "ranking": [],
           "thresholds": {"alias_evidence": 10.0},
           "effects": [{"effect": "ram_delay", "aliases": al}]}  # fmt: skip
    text = verdict_text(doc)
    assert text.startswith("the gap is explained by ram_delay; the held-out data cannot tell")
    assert "sensor_lag_both (held-out evidence 2.5 < 10, prediction cosine 0.998)" in text


def test_stop_starts_reach_a_stiff_narrow_stop():
    model = pj.load_config("bs129.yaml").model
    cands = E.catalogue(model, height=2.0, grid=(9.0, 14.0))
    stop = E.by_name(cands, "stop_element")
    w, k = stop.amplitude, stop.extra[0]
    assert stop.starts and all(w.lo <= a <= w.hi and k.lo <= b <= k.hi for a, b in stop.starts)
    # a stop 10-30 x stiffer and 10-30 x narrower than the configured law is among them
    assert any(a <= 0.1 * w.off and b >= 10 * k.off for a, b in stop.starts)
    assert (w.off, k.off) not in stop.starts  # the default start is not repeated
    # with K_hstf fitted by the baseline, the width alone has nothing to start from
    fixed = E.catalogue(model, height=2.0, grid=(9.0, 14.0), fitted_keys=("head.K_hstf",))
    assert E.by_name(fixed, "stop_element").starts == ()
    assert all(not c.starts for c in cands if c.name != "stop_element")


def test_start_variants_replace_the_slots_only():
    out = S.variants([1.0, 2.0, 3.0, 4.0], (2, 3), [(30.0, 40.0), (0.3, 0.4)])
    assert [list(v) for v in out] == [[1, 2, 3, 4], [1, 2, 30, 40], [1, 2, 0.3, 0.4]]


def test_starts_are_tried_at_the_baseline_fit_and_at_the_config():
    out = S.with_config_baseline([1.0, 2.0, 3.0, 4.0], [5.0, 2.0], (3,), [(40.0,)])
    assert [list(v) for v in out] == [[1, 2, 3, 4], [1, 2, 3, 40], [5, 2, 3, 4], [5, 2, 3, 40]]
    # a baseline fit that stayed at the config's values is not tried twice
    out = S.with_config_baseline([1.0, 2.0, 3.0], [1.0, 2.0], (2,), [(30.0,)])
    assert [list(v) for v in out] == [[1, 2, 3], [1, 2, 30]]


def test_refit_order_takes_a_significant_nonlinear_candidate_beyond_top_k():
    from fit.diagnose.score import refit_order

    rng = np.random.default_rng(1)
    Et = rng.normal(size=(3, 40, 5))  # five distinct columns
    ranked = [_col("a", 0), _col("b", 1), _col("stop", 2), _col("c", 3),
              _col("weak_stop", 4, significant=False)]  # fmt: skip
    names = lambda cols: [c["effect"] for c in cols]  # noqa: E731
    assert names(refit_order(ranked, Et, 2)) == ["a", "b"]
    nonlinear = {"stop", "weak_stop"}
    assert names(refit_order(ranked, Et, 2, nonlinear=nonlinear)) == ["a", "b", "stop"]
    # within top_k it is not taken twice; a candidate that is not significant is not taken
    assert names(refit_order(ranked, Et, 3, nonlinear=nonlinear)) == ["a", "b", "stop"]


def test_selection_stops_when_no_further_effect_can_be_confirmed(monkeypatch):
    """After an effect leaves less of the excess than min_effect_share of the baseline's, no
    further effect can be confirmed: the score test is not re-run (a saving, not a change)."""
    from fit.diagnose import refit as R
    from fit.diagnose import verdict as V

    leaf = E.Leaf("effects[{i}].x", "d", "s", 0.0, 1e-4, 1.0, True)
    cand = E.Candidate("ram_delay", "t", "p", leaf, make=lambda x, _=None: None)
    col = {"effect": "ram_delay", "column": 0, "significant": True, "score": 900.0,
           "p_value": 1e-12, "critical": 10.0, "admissible": True, "grid_value": None,
           "one_step_value": 0.1, "one_step_leaf": 0.1}  # fmt: skip
    W = NS(n_windows=2, channels=("frame_m",), mask=np.ones((2, 1, 5)), run_ids=("a",),
           run=np.zeros(2, int), target=np.ones((2, 1, 5)))  # fmt: skip
    key = "effects[0].x"

    def fake_refit(parts, *a, **k):
        return NS(rss=15.0, gap=0.05, n=10_000, iterations=3, params={key: 0.1}, by_band={}, V=None,
                  keymap={"ram_delay": (((leaf, key),), None)},
                  model_ch={"frame_m": np.full((2, 5), 0.5)})  # fmt: skip

    calls = []
    monkeypatch.setattr(R, "refit_joint", fake_refit)
    monkeypatch.setattr(V, "rescore", lambda *a: calls.append(a) or ([], np.ones((2, 5, 1))))
    before = NS(rss=1000.0, gap=0.3, params={}, model_ch={"frame_m": np.zeros((2, 5))})
    opts = DiagnoseOptions(max_effects=4, top_k=4, step_margin=0.1, min_effect_share=0.01,
                           min_excess_fraction=0.25)  # fmt: skip
    ctx = dict(model0=None, spec=NS(parameters=()), prep=NS(scale=np.ones(1)), W_train=W,
               W_test=W, W_all=W, noise=None, ds=None, opts=opts, options=None,
               freqs={"a": 5.0}, base_values={}, free_offsets=False)  # fmt: skip
    Et = np.ones((2, 5, 1))
    # what is left (15 - 10 = 5) is above a quarter of the residual, but below 1 % of the
    # baseline's excess (990): stop without a second score test
    steps, _, effects, final, _ = V.sequential(ctx, [col], Et, [cand], before, 10.0, lambda m: None)
    assert [e["effect"] for e in effects] == ["ram_delay"] and not calls
    assert effects[0]["aliases"] == [] and final.rss == 15.0
    # with a smaller share required, the score test runs again at the augmented model
    ctx["opts"] = dataclasses.replace(opts, min_effect_share=0.001)
    V.sequential(ctx, [col], Et, [cand], before, 10.0, lambda m: None)
    assert len(calls) == 1
