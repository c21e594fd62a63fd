"""python -m fit design: information, plans, identifiability, the command and its errors."""

import json

import jax.numpy as jnp
import numpy as np
import pytest
import yaml
from conftest import one_error

from fit.__main__ import main
from fit._loss import linearize, make_problem, window_arrays
from fit._optimise import _blocks, _schur
from fit._run import parameter_table, prepare, run_lm, short_name
from fit._spec import parse_fit_spec
from fit.design._candidates import Candidate
from fit.design._identify import combination_words, fitted_identifiability, identifiability
from fit.design._information import (
    Point,
    design_problem,
    profiled_by_group,
    run_information,
    scatter,
    simulate_candidates,
    start_noise_share,
    to_log_params,
)
from fit.design._plan import exchange, logdet, relaxation
from pantojax import find_config, load_config, load_dataset

# ---- information: a linear-Gaussian toy against its closed form


def test_linear_gaussian_information_with_profiled_offsets_is_the_closed_form():
    """y_k(t) = a sin(w t) + b cos(w t) + t c + offset_k + noise (sigma): over whole periods
    of m uniform samples, with each window's offset profiled out, the information of
    (a, b, c) is [[m/2, 0, S_sc], [0, m/2, S_cc], [S_sc, S_cc, m var(t)]] / sigma^2 with
    the centred sums S; a constant column would carry none."""
    K, m, sigma, dt = 3, 40, 0.2, 0.01
    t = np.arange(m) * dt
    w = 2 * np.pi / (m * dt) * 2  # two whole periods
    s, c = np.sin(w * t), np.cos(w * t)
    tc = t - t.mean()
    X = np.stack([s, c, t], axis=1) / sigma
    A = np.broadcast_to(X, (K, m, 3)).copy()
    B = np.ones((K, m, 1)) / sigma
    info = profiled_by_group(A, B, np.zeros(K, int), 1)[0]
    closed = (
        K
        / sigma**2
        * np.array([[m / 2, 0.0, s @ tc], [0.0, m / 2, c @ tc], [s @ tc, c @ tc, tc @ tc]])
    )
    np.testing.assert_allclose(info, closed, rtol=1e-9, atol=1e-9 * np.abs(closed).max())
    const = profiled_by_group(np.ones((K, m, 1)), B, np.zeros(K, int), 1)[0]
    assert abs(const[0, 0]) < 1e-9 * K * m / sigma**2


def test_ols_covariance_matches_the_inverse_information():
    """Monte Carlo: least squares over (a, b, offsets) scatters as the inverse information."""
    rng = np.random.default_rng(3)
    K, m, sigma = 4, 30, 0.5
    t = np.linspace(0, 1, m)
    A = np.stack([np.sin(7 * t), t**2], axis=1)
    info = profiled_by_group(
        np.broadcast_to(A / sigma, (K, m, 2)).copy(),
        np.ones((K, m, 1)) / sigma,
        np.zeros(K, int),
        1,
    )[0]
    design = np.zeros((K * m, 2 + K))
    design[:, :2] = np.tile(A, (K, 1))
    for k in range(K):
        design[k * m : (k + 1) * m, 2 + k] = 1.0
    est = [
        np.linalg.lstsq(design, rng.normal(0, sigma, K * m), rcond=None)[0][:2] for _ in range(4000)
    ]
    np.testing.assert_allclose(np.cov(np.asarray(est).T), np.linalg.inv(info), rtol=0.08)


def test_start_noise_sandwich_matches_monte_carlo():
    """Least squares over (a, b, each window's slope nuisance) with each window's start
    offset drawn, not estimated: its scatter is S^-1 (S + Q) S^-1."""
    rng = np.random.default_rng(5)
    K, m, sigma, s0 = 6, 25, 0.3, 0.4
    t = np.linspace(0, 1, m)
    A1 = np.stack([np.sin(5 * t), np.exp(-2 * t)], axis=1)
    B1 = t[:, None]  # the nuisance (a rate)
    G1 = np.exp(-3 * t)[:, None]  # what a start offset leaves
    A = np.broadcast_to(A1 / sigma, (K, m, 2)).copy()
    B = np.broadcast_to(B1 / sigma, (K, m, 1)).copy()
    G = np.broadcast_to(G1 / sigma, (K, m, 1)).copy()
    g = np.zeros(K, int)
    S = profiled_by_group(A, B, g, 1)[0]
    Q = start_noise_share(A, B, G, np.eye(1) * s0**2, g, 1)[0]
    X = np.zeros((K * m, 2 + K))
    X[:, :2] = np.tile(A1, (K, 1))
    for k in range(K):
        X[k * m : (k + 1) * m, 2 + k] = t
    est = []
    for _ in range(4000):
        y = rng.normal(0, sigma, K * m) + np.repeat(rng.normal(0, s0, K), m) * np.tile(G1[:, 0], K)
        est.append(np.linalg.lstsq(X, y, rcond=None)[0][:2])
    np.testing.assert_allclose(np.cov(np.asarray(est).T), scatter(S, Q), rtol=0.08, atol=1e-4)
    # and here it matters: the white-noise formula alone would be far off
    assert np.trace(scatter(S, Q)) > 2 * np.trace(np.linalg.inv(S))


# ---- on the rig model: the fit's own windows and normal matrix


SMALL_CANDS = [Candidate("sine", (6.0,), 0.003, 1.5), Candidate("sine", (12.0,), 0.003, 1.5)]


@pytest.fixture(scope="module")
def small():
    cfg = load_config("bs129.yaml")
    spec = parse_fit_spec(cfg)
    import dataclasses

    spec = dataclasses.replace(spec, window_s=0.2, windows_per_run=2, skip_s=0.3)
    point = Point(
        {k: spec.start[k] for k in spec.parameters}, {"frame_m": 2e-5, "head_rel_m": 1.5e-5}, {}
    )
    prob, u = design_problem(cfg, spec, point, height=2.0)
    sim = simulate_candidates(prob, u, SMALL_CANDS, spec, rate_hz=250.0, settle_s=1.0)
    return {"cfg": cfg, "spec": spec, "prob": prob, "u": u, "sim": sim}


def test_profiled_information_is_the_fits_schur_normal_matrix(small):
    """Per-run information summed = the fit's Schur-complement normal matrix on the same
    windows = the inverse of the globals' block of the inverse of the full (globals plus
    every window's rates) Gauss-Newton matrix."""
    prob, u, sim = small["prob"], small["u"], small["sim"]
    _, A, B, ok = (
        np.asarray(x)
        for x in linearize(prob, jnp.asarray(u), jnp.asarray(sim.V), window_arrays(sim.W))
    )
    assert ok.all()
    per_run = profiled_by_group(A, B, sim.W.run, len(sim.W.run_ids))
    S, _, _ = _schur(_blocks(np.zeros(A.shape[:2]), A, B), 0.0)
    np.testing.assert_allclose(per_run.sum(0), S, rtol=1e-9)
    K, m, P = A.shape
    N = B.shape[2]
    J = np.zeros((K * m, P + N * K))
    for k in range(K):
        J[k * m : (k + 1) * m, :P] = A[k]
        J[k * m : (k + 1) * m, P + N * k : P + N * (k + 1)] = B[k]
    full = np.linalg.inv(J.T @ J)[:P, :P]
    np.testing.assert_allclose(np.linalg.inv(full), S, rtol=1e-5)
    # and the log-parameter form is the same information under d log p / du
    info = run_information(prob, u, sim.V, sim.W, (2e-5, 1.5e-5)).S.sum(0)
    np.testing.assert_allclose(info, to_log_params(prob, u, S), rtol=1e-9)


def test_candidate_windows_start_on_the_simulated_trajectory(small):
    """The design's windows reproduce the long simulation they were cut from (r ~ 0 in
    noise units), so the information is taken on the run the rig would make."""
    from fit._loss import residuals

    prob, u, sim = small["prob"], small["u"], small["sim"]
    r, ok = residuals(prob, jnp.asarray(u), jnp.asarray(sim.V), window_arrays(sim.W))
    assert np.asarray(ok).all()
    assert np.max(np.abs(np.asarray(r))) < 1.0  # below one noise standard deviation


def _ram_share_setup(small):
    """The fit's profiled normal matrix (rates and start offsets) on the small windows, the
    design's ram share, and the fit's Gauss-Newton step for a ram error per run."""
    import dataclasses

    from fit._loss import residuals
    from fit.design._information import ram_noise_share, window_starts
    from pantojax import SolverOptions

    u, sim, spec = small["u"], small["sim"], small["spec"]
    # tight tolerances: the finite differences below must see the residual, not the solver
    tight = SolverOptions(rtol=1e-10, atol=1e-13, max_steps=200_000)
    prob = dataclasses.replace(small["prob"], options=tight)
    V4 = np.concatenate([sim.V, np.zeros_like(sim.V)], axis=1)
    _, A, B, ok = (
        np.asarray(x)
        for x in linearize(prob, jnp.asarray(u), jnp.asarray(V4), window_arrays(sim.W))
    )
    assert ok.all() and B.shape[2] == 4
    S = _schur(_blocks(np.zeros(A.shape[:2]), A, B), 0.0)[0]
    Si = np.linalg.inv(S)
    n = sim.W.t.shape[1]

    def step(errors):
        """-S^-1 g with each run's recorded ram off by errors[run] (recording samples)."""
        ram = sim.W.ram.copy()
        for i, err in enumerate(errors):
            for k, s0 in zip(np.flatnonzero(sim.W.run == i), window_starts(spec, 1.5)):
                j = int(round(s0 * 250.0))
                ram[k] = ram[k] + err[j : j + n]
        W = dataclasses.replace(sim.W, ram=ram)
        r, _ = residuals(prob, jnp.asarray(u), jnp.asarray(V4), window_arrays(W))
        return -Si @ _schur(_blocks(np.asarray(r), A, B), 0.0)[1]

    def share(sigma_r):
        return ram_noise_share(prob, u, V4, sim.W, A, B, sim.ram(sigma_r)).sum(0)

    return Si, step, share


def test_ram_noise_share_is_the_fits_linear_response_to_a_ram_error(small):
    """The fit's Gauss-Newton step for a ram error along each of the smoother's error
    directions (central differences through the fit's own residuals) gives, with their
    covariance sigma^2 (Phi^T Phi)^-1, the design's Q_ram."""
    from fit.design._information import sine_ram_directions

    Si, step, share = _ram_share_setup(small)
    sim, sigma_r, eps = small["sim"], 1e-5, 1e-5  # 10 um: linear, above the solver noise
    expected = 0.0
    for i, c in enumerate(SMALL_CANDS):
        phi = sine_ram_directions(c, settle_s=1.0, rate_hz=250.0)
        zero = np.zeros(phi.shape[0])
        D = np.stack(
            [
                (
                    step([eps * phi[:, j] if r == i else zero for r in range(2)])
                    - step([-eps * phi[:, j] if r == i else zero for r in range(2)])
                )
                / (2 * eps)
                for j in range(phi.shape[1])
            ],
            axis=1,
        )
        expected = expected + sigma_r**2 * D @ sim.ram_cinv[i] @ D.T
    np.testing.assert_allclose(Si @ share(sigma_r) @ Si, expected, rtol=1e-3, atol=0)


@pytest.mark.slow
@pytest.mark.xfail(
    strict=True,
    reason="known: the fit's smoother picks its model per run (a subharmonic base in 15-25 %"
    " of these runs, by BIC and SURE on the noise itself), which the design's six error"
    " directions leave out; measured sd ratios 1.11-1.23 (benchmarks/README_design.md)",
)
def test_ram_noise_share_matches_the_fits_smoother_monte_carlo(small):
    """Ram sensor noise smoothed by the fit's own smoother (`fit._ram.fit_ram`, its
    frequency estimated) moves the fit's Gauss-Newton step with the covariance
    S^-1 Q_ram S^-1 the design predicts."""
    from fit._ram import fit_ram

    Si, step, share = _ram_share_setup(small)
    sigma_r = 1e-5
    predicted = Si @ share(sigma_r) @ Si
    rng = np.random.default_rng(14)
    tr = np.arange(376) / 250.0
    steps = []
    for _ in range(200):
        errs = []
        for i, c in enumerate(SMALL_CANDS):
            clean = c.ram(1.0 + tr)
            noisy = clean + rng.normal(0, sigma_r, tr.size)
            errs.append(fit_ram(tr, noisy, 6.0 * (i + 1)).smoothed - clean)
        steps.append(step(errs))
    ratio = np.sqrt(np.diag(np.cov(np.asarray(steps).T)) / np.diag(predicted))
    assert np.all((ratio > 0.8) & (ratio < 1.2)), ratio  # sd of the ratio at 200 draws: 5 %
    # and it matters here: against the white sensor noise's own scatter
    assert np.max(np.diag(predicted) / np.diag(Si)) > 0.05


def test_in_hand_prediction_is_the_fits_gauss_newton_stderr():
    """On the shipped bs129-mini, the design's stderr from the fit's residual variance and
    channel scales equal the fit's own Gauss-Newton stderr at the same point."""
    import dataclasses

    cfg = load_config("bs129.yaml")
    spec = dataclasses.replace(
        parse_fit_spec(
            cfg,
            dataset_override=str(
                find_config("bs129.yaml").parent.parent / "datasets" / "bs129-mini"
            ),
        ),
        max_iterations=2,
    )
    ds = load_dataset(spec.dataset)
    prep = prepare(spec, ds)
    from fit._run import build_problem

    prob, start = build_problem(cfg, prep)
    res = run_lm(prob, start, prep.W_fit, spec)
    names = [short_name(k) for k in spec.parameters]
    table, _ = parameter_table(prob, res, names, ["-"] * 5, list(spec.parameters))
    p = np.asarray(prob.to_params(jnp.asarray(res.state.u)))
    sigma = {c: np.sqrt(res.sigma2) / s for c, s in zip(spec.channels, prep.scale)}
    point = Point(dict(zip(spec.parameters, p)), sigma, {})
    dprob, du = design_problem(cfg, spec, point, height=prep.height)
    info = run_information(
        dprob, du, res.state.V, prep.W_fit, (1e-5, 1e-5), offsets=spec.start_offsets
    ).S.sum(0)
    se = np.sqrt(np.diag(np.linalg.inv(info))) * p
    np.testing.assert_allclose(se, [table[n]["stderr"] for n in names], rtol=1e-4)


# ---- plans


def _random_infos(seed=0, n=40, P=4):
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(n, 2, P)) * rng.uniform(0.2, 3.0, size=(n, 1, P))
    return np.einsum("nkp,nkq->npq", X, X), rng.choice([10.0, 20.0, 30.0], size=n)


def test_exchange_and_relaxation_improve_logdet_within_budget():
    info, cost = _random_infos()
    budget = 200.0
    rng = np.random.default_rng(1)
    best_random = -np.inf
    for _ in range(300):  # random feasible plans
        counts, left = np.zeros(len(info), int), budget
        for i in rng.permutation(len(info)):
            while cost[i] <= left and rng.random() < 0.5:
                counts[i] += 1
                left -= cost[i]
        best_random = max(best_random, logdet(np.einsum("i,ipq->pq", counts, info)))
    ex = exchange(info, cost, budget)
    rel, bound = relaxation(info, cost, budget)
    for plan in (ex, rel):
        assert plan.seconds <= budget + 1e-9
        assert plan.counts @ cost == pytest.approx(plan.seconds)
        assert plan.logdet > best_random
        assert plan.logdet <= bound + 1e-9  # the continuous optimum bounds every plan
    # exchanges only ever raise log det from where they start
    start = np.zeros(len(info), int)
    start[np.argsort(cost)[:4]] = 1
    s0 = logdet(np.einsum("i,ipq->pq", start, info) + 1e-12 * np.eye(4))
    assert exchange(info, cost, budget, start=start).logdet >= s0


# ---- identifiability in words


def test_words_name_the_combination():
    names = ["K_h", "B_h", "BRKWY"]
    assert combination_words(np.array([0.7, 0.05, 0.7]), names) == "K_h and BRKWY move together"
    assert "trades off against BRKWY" in combination_words(np.array([0.7, 0.0, -0.7]), names)
    assert combination_words(np.array([0.0, 1.0, 0.1]), names) == "B_h on its own"
    rep = identifiability(
        np.array([[1e6, 0, 0], [0, 1e4, 0], [0, 0, 1.0]]), names, fixers=lambda v: ["sine 6 Hz"]
    )
    assert rep["combinations"][0]["words"] == "BRKWY on its own"
    assert rep["combinations"][0]["weak"] and "sine 6 Hz" in rep["summary"]


def test_fitted_identifiability_from_a_covariance():
    cfg = load_config("bs129.yaml")
    spec = parse_fit_spec(cfg)
    keys = list(spec.parameters)
    prob = make_problem(
        cfg.model,
        (),
        keys,
        [spec.bounds[k] for k in keys],
        height=2.0,
        channels=spec.channels,
        scale=[1.0, 1.0],
        options=None,
    )
    u = np.asarray(prob.from_params(jnp.asarray([spec.start[k] for k in keys])))
    d = np.asarray(prob.dparams_du(jnp.asarray(u))) / np.asarray(prob.to_params(jnp.asarray(u)))
    corr = np.eye(5)
    corr[0, 2] = corr[2, 0] = 0.999  # log K_h and log BRKWY strongly tied
    cov_logp = 1e-4 * corr
    cov_u = cov_logp / np.multiply.outer(d, d)
    rep = fitted_identifiability(prob, u, cov_u, [short_name(k) for k in keys])
    worst = rep["combinations"][0]
    assert "K_h" in worst["words"] and "BRKWY" in worst["words"]
    # positively correlated errors: raising both together is what the data cannot see
    assert worst["words"] == "K_h and BRKWY move together"


# ---- the command


@pytest.fixture(scope="module")
def tiny_config(tmp_path_factory):
    """bs129.yaml on the shipped bs129-mini with short windows (a quick design)."""
    root = tmp_path_factory.mktemp("design")
    doc = yaml.safe_load(find_config("bs129.yaml").read_text())
    doc["fit"]["dataset"] = str(find_config("bs129.yaml").parent.parent / "datasets" / "bs129-mini")
    doc["fit"]["windows"] = {"length_s": 0.2, "per_run": 2, "skip_s": 0.3}
    doc["fit"]["output"] = str(root / "results")
    p = root / "tiny.yaml"
    p.write_text(yaml.safe_dump(doc, sort_keys=False))
    return root, p


def _quick(cfg, *extra):
    return [
        "design",
        "--config",
        str(cfg),
        "--frequencies",
        "2",
        "6",
        "--amplitudes",
        "0.003",
        "--durations-s",
        "1.5",
        "--settle-s",
        "1",
        "--budget-s",
        "3",
        "--quiet",
        *extra,
    ]


@pytest.mark.slow  # about 25 s on 2 cores
def test_design_writes_plan_json_and_figure_and_never_overwrites(tiny_config, capsys):
    root, cfg = tiny_config
    out = root / "d1"
    assert main(_quick(cfg, "--out", str(out), "--json")) == 0
    doc = json.loads(capsys.readouterr().out)
    assert {p.name for p in out.iterdir()} >= {"plan.yaml", "design.json", "design.png"}
    assert json.loads((out / "design.json").read_text())["plan"] == doc["plan"]
    plan = yaml.safe_load((out / "plan.yaml").read_text())
    assert plan["total_test_time_s"] <= 3.0 and len(plan["runs"]) == 2
    for r in plan["runs"]:
        assert {"id", "file", "frequency_hz", "amplitude_m", "duration_s"} <= set(r)
        if r["excitation"] != "sine":
            assert (out / r["ram_trace"]).is_file()
    for key in ("plan", "in_hand", "in_hand_plus_plan"):
        assert set(doc[key]["predicted"]["stderr"]) == {"K_h", "B_h", "BRKWY", "K_f", "m_red"}
        assert doc[key]["identifiability"]["summary"].startswith("worst-determined")
    assert doc["method_comparison"]["chosen"] in doc["method_comparison"]
    before = (out / "design.json").read_text()
    assert main(_quick(cfg, "--out", str(out))) == 2
    assert "exists" in one_error(capsys.readouterr().err)
    assert (out / "design.json").read_text() == before


@pytest.mark.parametrize(
    "extra, match",
    [
        (["--budget-s", "1"], "impossible budget"),
        (["--budget-s", "-3"], "--budget-s"),
        (["--effects", "link_mod"], "did you mean 'link_mode'"),
        (["--amplitudes", "0.04"], "not one the rig can drive"),
        (["--frequencies", "25"], "outside the rig's 1-20 Hz"),
        (["--frequencies", "3", "7"], "none of the frequencies"),
        (["--durations-s", "0.4"], "too short for the fit's windows"),
    ],
)
def test_bad_options_exit_2_with_one_line(tiny_config, capsys, extra, match):
    _, cfg = tiny_config
    assert main(_quick(cfg, *extra)) == 2
    assert match in one_error(capsys.readouterr().err)


_FIVE = ('{"parameters": {"K_h": {"value": 9580}, "B_h": {"value": 300}, "BRKWY": {"value":'
         ' 260}, "K_f": {"value": 6e4}, "m_red": {"value": 6}}')


@pytest.mark.parametrize(
    "content, match",
    [
        ("{not json", "not valid JSON"),
        ('{"parameters": {}}', "no value for head.K_h"),
        (
            '{"parameters": {"K_h": {"value": 9580}, "B_h": {"value": 300}, "BRKWY": {"value":'
            ' 260}, "K_f": {"value": 6e4}, "m_red": {"value": 6}}}',
            "residual_variance",
        ),
        (_FIVE + ', "optimiser": [1]}', "residual_variance"),
        (_FIVE + ', "optimiser": {"residual_variance": Infinity}}', "got inf"),
        (_FIVE + ', "optimiser": {"residual_variance": 1.0}, "windows": [1]}',
         "windows.channel_scale_1_m"),
        (_FIVE + ', "optimiser": {"residual_variance": 1.0}, "windows": {"channels":'
         ' [["frame_m"], ["head_rel_m"]], "channel_scale_1_m": [1.0, 1.0]}}',
         "windows.channel_scale_1_m"),
        ('{"parameters": {"K_h": {"value": 1' + "0" * 400 + '}}}', "finite number"),
    ],
)
def test_bad_fitted_json_exits_2(tiny_config, tmp_path, capsys, content, match):
    _, cfg = tiny_config
    f = tmp_path / "fitted.json"
    f.write_text(content)
    assert main(_quick(cfg, "--fitted", str(f))) == 2
    assert match in one_error(capsys.readouterr().err)


@pytest.mark.slow
def test_design_on_the_shipped_sweep_predicts_the_fits_stderr(tmp_path, capsys):
    """The whole chain on the shipped data: python -m fit, then python -m fit design
    --fitted; the in-hand prediction is the fit's Gauss-Newton stderr (within 1 %: the
    design refines the rates at the fitted parameters itself)."""
    assert (
        main(["--config", "bs129.yaml", "--out", str(tmp_path / "fit"), "--no-figures", "--quiet"])
        == 0
    )
    fitted = json.loads((tmp_path / "fit" / "fitted.json").read_text())
    assert "identifiability" in fitted
    capsys.readouterr()
    assert (
        main(
            [
                "design",
                "--config",
                "bs129.yaml",
                "--fitted",
                str(tmp_path / "fit" / "fitted.json"),
                "--out",
                str(tmp_path / "d"),
                "--json",
                "--quiet",
            ]
        )
        == 0
    )
    doc = json.loads(capsys.readouterr().out)
    for n, e in fitted["parameters"].items():
        white = doc["in_hand"]["predicted_white"]["stderr"][n]
        assert white == pytest.approx(e["stderr"], rel=0.01)


@pytest.mark.slow  # about 20 s on 2 cores
def test_effects_detectability_is_reported(tiny_config, capsys):
    """--effects: the smallest ram delay the score test would see, for plan and data in
    hand; more information means a smaller detectable delay."""
    root, cfg = tiny_config
    assert main(_quick(cfg, "--out", str(root / "d-eff"), "--json", "--effects", "ram_delay")) == 0
    e = json.loads(capsys.readouterr().out)["effects"]
    d = e["effects"]["ram_delay"]
    assert d["unit"] == "s" and 0 < d["plan_detectable"] < 0.015
    assert 0 < d["in_hand_detectable"]
    assert e["critical_two_sided"] > e["critical_one_sided"] > 0
