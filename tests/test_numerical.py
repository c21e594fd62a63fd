"""Numerical failures of the fit end in a result or one clear message, never a traceback:
singular nuisance blocks and normal matrices (pseudo-inverse with a stated condition
threshold), parameters the data do not fix, parameters pinned at a bound, a Jacobian that
stops being finite."""

import json

import numpy as np
import pytest
import yaml
from conftest import one_error

import fit._optimise as O
from fit.__main__ import main


def _arrow(rng, K=4, m=30, P=3):
    r = rng.normal(size=(K, m))
    A = rng.normal(size=(K, m, P))
    B = rng.normal(size=(K, m, 2))
    return r, A, B


def test_psd_pinv_inverts_the_regular_part_and_flags_the_null_space():
    Q, _ = np.linalg.qr(np.random.default_rng(0).normal(size=(3, 3)))
    M = Q @ np.diag([4.0, 1.0, 1e-14]) @ Q.T
    Minv, null, _ = O.psd_pinv(M)
    assert null.tolist() == [True, False, False]
    expect = Q @ np.diag([0.25, 1.0, 0.0]) @ Q.T
    np.testing.assert_allclose(Minv, expect, atol=1e-12)
    Minv, null, _ = O.psd_pinv(np.zeros((2, 2, 2)))  # batched, all zero: no inverse at all
    assert null.all() and not Minv.any()


def test_schur_survives_a_window_whose_two_rates_act_alike():
    """Two collinear nuisance columns made `np.linalg.inv` raise `Singular matrix` in the
    final covariance (lambda = 0), the traceback of issue 10."""
    r, A, B = _arrow(np.random.default_rng(1))
    B[0, :, 1] = B[0, :, 0]
    S, g, Binv = O._schur(O._blocks(r, A, B), 0.0)
    assert np.isfinite(S).all() and np.isfinite(g).all() and np.isfinite(Binv).all()
    du, dV = O._step(O._blocks(r, A, B), 1e-2)
    assert np.isfinite(du).all() and np.isfinite(dV).all()


def test_a_parameter_without_influence_gets_no_step_and_is_not_identified():
    r, A, B = _arrow(np.random.default_rng(2))
    A[:, :, 1] = 0.0
    blocks = O._blocks(r, A, B)
    du, _ = O._step(blocks, 1e-2)
    assert du[1] == 0.0 and np.isfinite(du).all()
    cov, robust, c = O._covariance(blocks, 1.0, r.shape[0], True)
    assert c.ok and c.not_identified == [1] and "singular" in c.reason
    assert c.condition > O.COND_MAX and cov[1, 1] == 0.0 and np.isfinite(robust).all()


def test_two_parameters_that_trade_off_exactly_are_both_not_identified():
    r, A, B = _arrow(np.random.default_rng(3))
    A[:, :, 2] = 2.0 * A[:, :, 0]
    _, _, c = O._covariance(O._blocks(r, A, B), 1.0, r.shape[0], True)
    assert c.not_identified == [0, 2]


def test_a_non_finite_jacobian_gives_no_covariance_rather_than_a_traceback():
    r, A, B = _arrow(np.random.default_rng(4))
    A[1, 3, 0] = np.nan
    cov, _, c = O._covariance(O._blocks(r, A, B), 1.0, r.shape[0], O._finite(r, A, B))
    assert not c.ok and np.isnan(cov).all() and c.not_identified == [0, 1, 2]


def _config(tiny, tmp_path, edit):
    doc = json.loads(json.dumps(tiny["doc"]))
    edit(doc)
    doc["fit"]["output"] = str(tmp_path / "results")
    p = tmp_path / "c.yaml"
    p.write_text(yaml.safe_dump(doc))
    return p


def _m_red_pinned(doc):
    doc["rig"]["m_red"]["value"] = 0.25
    doc["fit"]["parameters"]["rig.m_red"] = {"bounds": [0.2, 0.3]}
    doc["fit"]["optimiser"]["max_iterations"] = 8


def test_a_parameter_driven_to_its_bound_is_reported_at_the_bound(tiny, tmp_path, capsys):
    """The data want m_red = 6 kg; bounds [0.2, 0.3] kg pin it at the upper bound, which made
    the normal matrix singular. Now: a result, `at_bound`, stderr null with a reason."""
    cfg = _config(tiny, tmp_path, _m_red_pinned)
    rc = main(["--config", str(cfg), "--json", "--quiet", "--no-figures"])
    out = capsys.readouterr()
    assert rc == 0, out.err
    doc = json.loads(out.out)
    m = doc["parameters"]["m_red"]
    assert m["at_bound"] == "upper" and m["stderr"] is None and m["stderr_robust"] is None
    assert "upper bound 0.3" in m["stderr_reason"] and m["weakly_identified"]
    assert "warning: m_red: no standard error" in out.err and "Traceback" not in out.err
    others = [p for n, p in doc["parameters"].items() if n != "m_red"]
    assert all(p["at_bound"] is None for p in others)
    i = doc["correlation"]["names"].index("m_red")
    row = doc["correlation"]["matrix"][i]
    assert row[i] == 1.0 and all(x is None for j, x in enumerate(row) if j != i)
    assert doc["optimiser"]["covariance"]["singular_threshold"] == O.COND_MAX


def test_a_jacobian_that_stops_being_finite_ends_with_exit_1(tiny, tmp_path, capsys,
                                                             monkeypatch):
    """A numerical failure mid-fit (here made by poisoning the Jacobian after the first
    linearisation) keeps what the fit reached, says so in one line and exits 1."""
    real = O.linearize
    calls = []

    def poisoned(*a):
        r, A, B, ok = real(*a)
        calls.append(1)
        if len(calls) > 1:
            A = np.array(A, copy=True)
            A[0, 0, 0] = np.nan
        return r, A, B, ok

    monkeypatch.setattr(O, "linearize", poisoned)
    out_dir = tmp_path / "out"
    cfg = _config(tiny, tmp_path, lambda d: None)
    rc = main(["--config", str(cfg), "--quiet", "--no-figures", "--out", str(out_dir)])
    err = capsys.readouterr().err
    assert rc == 1
    line = one_error(err)
    assert "the Jacobian is not finite after iteration 1" in line and "fitted.json" in line
    doc = json.loads((out_dir / "fitted.json").read_text())
    assert doc["optimiser"]["converged"] is False
    assert all(p["stderr"] is None for p in doc["parameters"].values())


@pytest.mark.parametrize("value", ["abc", True, float("inf")])
def test_diagnose_fitted_json_with_a_bad_value_is_one_line(tiny, tmp_path, value):
    """`InputError` was given `where` positionally: a TypeError traceback instead."""
    from fit._spec import parse_fit_spec
    from fit.diagnose.baseline import fitted_values
    from pantojax import InputError, load_config

    spec = parse_fit_spec(load_config(str(tiny["config"])))
    p = tmp_path / "fitted.json"
    params = {k.split(".")[1]: {"key": k, "value": spec.start[k]} for k in spec.parameters}
    params["K_h"]["value"] = value
    p.write_text(json.dumps({"parameters": params}))
    with pytest.raises(InputError, match=r"fitted.json: parameters.head.K_h.value must be"):
        fitted_values(str(p), spec)


def test_diagnose_reads_a_fitted_json_with_a_parameter_at_its_bound(tiny, tmp_path):
    """A fit that ends at a bound writes the bound itself; `fit diagnose --fitted` refused it
    as 'outside the config's bounds'."""
    from fit._spec import parse_fit_spec
    from fit.diagnose.baseline import fitted_values
    from pantojax import load_config

    spec = parse_fit_spec(load_config(str(tiny["config"])))
    params = {k.split(".")[1]: {"key": k, "value": spec.start[k]} for k in spec.parameters}
    params["m_red"]["value"] = spec.bounds["rig.m_red"][0]
    p = tmp_path / "fitted.json"
    p.write_text(json.dumps({"parameters": params}))
    assert fitted_values(str(p), spec)["rig.m_red"] == spec.bounds["rig.m_red"][0]
