"""The fit: parameter recovery on data made by the fitted model itself, the command end to
end, checkpoint/resume, and every bad-input path."""

import dataclasses
import json

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest
import yaml
from conftest import selfmade_dataset

import pantojax as pj
from fit.__main__ import main
from fit._optimise import LMState, levenberg_marquardt
from fit._run import build_problem, prepare, run_lm
from fit._spec import parse_fit_spec
from pantojax import find_config, leaf_getter

TRUTH = {"head.K_h": 9200.0, "head.B_h": 280.0, "head.BRKWY": 250.0, "rig.K_f": 55000.0,
         "rig.m_red": 5.0}
# 30 % off, in both directions
START = {"head.K_h": 1.3, "head.B_h": 0.7, "head.BRKWY": 1.3, "rig.K_f": 0.7, "rig.m_red": 1.3}
FREQS = (4.0, 6.0, 9.0, 12.0, 7.0)


def _config_doc():
    return yaml.safe_load(find_config("bs129.yaml").read_text())


def _model_with(values):
    m = pj.load_config("bs129.yaml").model
    for k, v in values.items():
        m = eqx.tree_at(leaf_getter(k), m, jnp.asarray(v))
    return m


@pytest.fixture(scope="module")
def selfmade(tmp_path_factory):
    """A dataset made by the rig model itself at TRUTH, with 0.01 mm sensor noise."""
    root = tmp_path_factory.mktemp("selfmade")
    ds = selfmade_dataset(root / "ds", _model_with(TRUTH), FREQS, duration=3.0, seed=7)
    doc = _config_doc()
    for k, factor in START.items():
        sec, key = k.split(".")
        doc[sec][key]["value"] = TRUTH[k] * factor
    doc["fit"]["dataset"] = str(ds)
    doc["fit"]["split"] = {"heldout_hz": [7.0], "fit_max_hz": 13.5}
    doc["fit"]["windows"] = {"length_s": 0.5, "per_run": 3, "skip_s": 0.5}
    doc["fit"]["output"] = str(root / "results")
    cfg = root / "selfmade.yaml"
    cfg.write_text(yaml.safe_dump(doc))
    return {"root": root, "dataset": ds, "config": cfg, "doc": doc}


def test_recovers_parameters_from_30_percent_off(selfmade, capsys):
    rc = main(["--config", str(selfmade["config"]), "--json", "--quiet"])
    out = capsys.readouterr()
    assert rc == 0, out.err
    doc = json.loads(out.out)
    for key, true in TRUTH.items():
        p = doc["parameters"][key.split(".")[1]]
        err = abs(p["value"] - true)
        if p["weakly_identified"]:
            assert err < 3 * p["stderr"], (key, p)
        else:
            assert err < 0.02 * true, (key, p, true)
    roles = {r["id"]: r["role"] for r in doc["runs"]}
    assert roles["f07"] == "heldout" and roles["f06"] == "fit"
    assert doc["heldout_gap"]["all"] < 0.05  # the model itself: only noise is left
    assert doc["dataset"]["synthetic"] is True
    c = np.asarray(doc["correlation"]["matrix"])
    assert np.allclose(np.diag(c), 1.0) and np.allclose(c, c.T)
    results = sorted((selfmade["root"] / "results").iterdir())
    assert len(results) == 1
    folder = results[0]
    assert json.loads((folder / "fitted.json").read_text())["parameters"] == doc["parameters"]
    assert (folder / "residual_by_frequency.png").is_file()
    assert (folder / "runs" / "f06.png").is_file() and (folder / "spectra" / "f07.png").is_file()
    assert not (folder / "checkpoint.json").exists()


@pytest.mark.slow  # about 25 s on 2 cores (two runs of the command)
def test_never_overwrites_an_earlier_results_folder(selfmade):
    args = ["--config", str(selfmade["config"]), "--quiet", "--no-figures", "--max-iterations", "0"]
    assert main(args) == 0
    assert main(args) == 0
    names = sorted(p.name for p in (selfmade["root"] / "results").iterdir())
    assert names[-2:] == ["selfmade-2", "selfmade-3"] or names == ["selfmade", "selfmade-2"]


def test_a_non_empty_out_folder_is_refused_before_any_work(selfmade, capsys, monkeypatch):
    import fit._fitting

    out = selfmade["root"] / "mine"
    out.mkdir()
    (out / "notes.txt").write_text("keep me")
    args = ["--config", str(selfmade["config"]), "--quiet", "--no-figures", "--out", str(out)]

    def no_work(*a, **k):
        raise AssertionError("the fit started before the --out check")

    monkeypatch.setattr(fit._fitting, "prepare", no_work)
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "--out" in err and "not empty" in err and "Traceback" not in err
    assert (out / "notes.txt").read_text() == "keep me"


def _small_problem(selfmade):
    cfg = pj.load_config(str(selfmade["config"]))
    spec = parse_fit_spec(cfg)
    prep = prepare(spec, pj.load_dataset(spec.dataset))
    return cfg, spec, prep


@pytest.mark.slow  # about 25 s on 2 cores (8 LM iterations)
def test_interrupt_keeps_a_checkpoint_and_resume_finishes_identically(selfmade):
    cfg, spec, prep = _small_problem(selfmade)
    spec = dataclasses.replace(spec, max_iterations=4)
    prob, start = build_problem(cfg, prep)
    full = run_lm(prob, start, prep.W_fit, spec)
    saved = []

    def stop_at_two(it, *_):
        if it == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_lm(prob, start, prep.W_fit, spec, progress=stop_at_two, checkpoint=saved.append)
    assert saved and saved[-1]["iteration"] == 2
    state = LMState.from_json(json.loads(json.dumps(saved[-1])))
    resumed = run_lm(prob, start, prep.W_fit, spec, state=state)
    assert resumed.n_iterations == full.n_iterations
    np.testing.assert_allclose(resumed.state.u, full.state.u, rtol=0, atol=1e-12)


def test_free_offsets_take_each_windows_constant_out(selfmade):
    """`Problem.free_offsets`: a window's residual is the same whatever constant is added to a
    channel's data (the offset is profiled out), has zero mean per channel, and equals the
    plain residual less its mean."""
    from fit._loss import residuals, window_arrays

    cfg, spec, prep = _small_problem(selfmade)
    prob, start = build_problem(cfg, prep)
    free = dataclasses.replace(prob, free_offsets=True)
    W = prep.W_fit
    u = jnp.asarray(prob.from_params(jnp.asarray(start)))
    V = jnp.asarray(W.rate0)
    shifted = dataclasses.replace(W, target=W.target + np.array([3e-5, -2e-5])[None, :, None])
    K, C, n = W.target.shape
    r_plain = np.asarray(residuals(prob, u, V, window_arrays(W))[0]).reshape(K, C, n)
    r_free = np.asarray(residuals(free, u, V, window_arrays(W))[0]).reshape(K, C, n)
    r_shift = np.asarray(residuals(free, u, V, window_arrays(shifted))[0]).reshape(K, C, n)
    np.testing.assert_allclose(r_shift, r_free, rtol=0, atol=1e-9)
    seen = W.mask > 0
    assert np.max(np.abs(np.sum(r_free, axis=2))) < 1e-9
    expect = (r_plain - np.sum(r_plain, 2, keepdims=True) / seen.sum(2, keepdims=True)) * seen
    np.testing.assert_allclose(r_free, expect, rtol=0, atol=1e-12)


def test_levenberg_marquardt_reports_a_failed_start(selfmade):
    cfg, spec, prep = _small_problem(selfmade)
    prob, start = build_problem(cfg, prep)
    from fit._loss import window_arrays
    from fit._optimise import FitFailed

    u = np.asarray(prob.from_params(jnp.asarray(start)))
    V = np.full_like(prep.W_fit.rate0, np.nan)
    with pytest.raises(FitFailed, match="could not be simulated"):
        levenberg_marquardt(prob, window_arrays(prep.W_fit), LMState(u, V, 1e-2, 0, 0.0, []),
                            max_iterations=1, tolerance=1e-6)


def _bad(selfmade, tmp_path, edit):
    doc = json.loads(json.dumps(selfmade["doc"]))
    edit(doc)
    p = tmp_path / "bad.yaml"
    p.write_text(yaml.safe_dump(doc))
    return p


@pytest.mark.parametrize(
    "edit, match",
    [
        (lambda d: d["fit"].update(dataset="no/such/folder"), "fit.dataset"),
        (lambda d: d["fit"].update(parameters={"head.K_hh": {}}), "did you mean 'head.K_h'"),
        (lambda d: d["fit"].update(parameters={"head.K_h": {"bounds": [5.0]}}), "bounds"),
        (lambda d: d["fit"].update(parameters={"head.K_h": {"bounds": [1.0, 10.0]}}),
         "outside its bounds"),
        (lambda d: d["fit"].update(split={"heldout_hz": [4.0, 6.0, 7.0, 9.0, 12.0]}),
         "no run is left to fit"),
        (lambda d: d["fit"].update(windows={"length_s": 10.0}), "too short for windows"),
        (lambda d: d["fit"].update(windows={"per_rum": 3}), "did you mean 'per_run'"),
        (lambda d: d["fit"].update(channels=["frame_mm"]), "fit.channels"),
        (lambda d: d["fit"].update(optimiser={"max_iterations": 0.5}), "whole number"),
    ],
)
def test_bad_fit_config_exits_2_with_one_line(selfmade, tmp_path, capsys, edit, match):
    cfg = _bad(selfmade, tmp_path, edit)
    assert main(["--config", str(cfg), "--quiet", "--no-figures"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error:") and match in err[0], err


def test_bad_command_line_exits_2(selfmade, tmp_path, capsys):
    cfg = str(selfmade["config"])
    for argv, match in (
        (["--config", cfg, "--resume", str(tmp_path)], "checkpoint.json"),
        (["--config", cfg, "--max-iterations", "-1"], "--max-iterations"),
        (["--config", "missing.yaml"], "not found"),
        (["--config", cfg, "--bogus"], "unrecognized"),
    ):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert match in err and "Traceback" not in err, (argv, err)


def test_windows_never_make_up_samples_across_a_gap():
    """Missing samples (empty CSV cells) are masked on the window grid, and no grid value is
    interpolated across a gap, however the grid's rounding falls."""
    from fit._windows import _on_grid

    t = np.arange(200) / 250.0
    x = np.sin(2 * np.pi * 10.0 * t)
    x[[20, 21]] = np.nan  # a two-sample hole
    x[100:140] = np.nan  # a 160 ms gap
    x[60] = np.nan  # one lost sample
    for shift in (0.0, 1e-13, -1e-13, 0.3 / 250.0, 0.5 / 250.0, 0.7 / 250.0):
        tw = t[:-1] + shift
        v, m = _on_grid(t, x, tw)
        good = m > 0
        # every kept value is the recording (or a neighbour-to-neighbour interpolation of it)
        assert np.abs(v[good] - np.sin(2 * np.pi * 10.0 * tw[good])).max() < 0.07
        for lo, hi in ((20, 21), (100, 139), (60, 60)):
            assert not good[(tw >= t[lo] - 0.6 / 250) & (tw <= t[hi] + 0.4 / 250)].any()
        assert good.sum() >= len(tw) - 2 * (2 + 40 + 1) - 2
    full = np.sin(2 * np.pi * 10.0 * t)
    v, m = _on_grid(t, full, t + 1e-13)
    assert m.all() and np.allclose(v, full, atol=1e-9)


def test_run_figures_of_a_frame_only_fit_raise_no_warning(tmp_path):
    """fit.channels: [frame_m] put the legend on the empty head_rel_m panel (matplotlib's
    'No artists with labels found' UserWarning on stderr)."""
    import warnings
    from types import SimpleNamespace as NS

    from fit._report import _run_figures

    t = np.linspace(0.0, 0.5, 51)
    wset = NS(run_ids=("r1",), run=np.array([0]), t=t[None], ram=np.sin(t)[None] * 1e-3,
              channels=("frame_m",), target=np.cos(t)[None, None] * 1e-3)
    evn = NS(model={"frame_m": np.cos(t)[None] * 1e-3})
    ds = NS(run=lambda rid: NS(frequency_hz=6.0))
    (tmp_path / "runs").mkdir()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        files = _run_figures(tmp_path, ds, wset, evn, {"r1": "fit"}, {"r1": "r1"})
    assert files == ["runs/r1.png"] and (tmp_path / "runs" / "r1.png").is_file()


def test_window_programs_agree_on_the_residual_and_the_jacobian(selfmade):
    import jax

    from fit import _loss
    from fit._run import start_nuisance

    cfg = pj.load_config(str(selfmade["config"]))
    spec = parse_fit_spec(cfg)
    prep = prepare(spec, pj.load_dataset(spec.dataset))
    prob, start = build_problem(cfg, prep)
    u = np.asarray(prob.from_params(jnp.asarray(start))) * 1.05
    V = start_nuisance(prep.W_fit, spec.start_offsets)
    W = _loss.window_arrays(prep.W_fit)
    r, A, B, ok = _loss.linearize(prob, u, V, W)
    r0, ok0 = _loss.residuals(prob, u, V, W)
    ch, ok1 = _loss.window_channels(prob, u, V, W)
    assert ok.all() and ok0.all() and ok1.all()
    # the fit's costs compare like with like: linearize's residual is the plain solve's
    np.testing.assert_array_equal(r, r0)
    # given that residual (an accepted trial's), it solves for the Jacobians alone: the same
    _, Ak, Bk, _ = _loss.linearize(prob, u, V, W, (r0, ok0))
    np.testing.assert_array_equal(Ak, A)
    np.testing.assert_array_equal(Bk, B)
    # residuals and channels are one program: the channels are what the residual compares
    k, c = 1, prob.channels[0]
    n = W["t"].shape[1]
    want = (ch[c][k] - W["target"][k, 0]) * W["mask"][k, 0] * float(prob.scale[0])
    np.testing.assert_allclose(r0[k, :n], want, rtol=1e-12, atol=1e-15)
    # the Jacobian is jax.jacfwd's of the same residual, and the one-pass form
    # (weighed_jacfwd, the score test's) gives it with its primal within solver tolerance
    fwd = dataclasses.replace(prob.options, adjoint="forward")
    w = jax.tree_util.tree_map(lambda x: x[k], W)

    def f(uu, vv):
        return _loss.window_residual(prob, uu, vv, w, fwd)

    uj, vj = jnp.asarray(u), jnp.asarray(V[k])
    Aw, Bw = jax.jacfwd(lambda uu, vv: f(uu, vv)[0], argnums=(0, 1))(uj, vj)
    np.testing.assert_allclose(A[k], Aw, rtol=0, atol=1e-6 * np.abs(A[k]).max())
    np.testing.assert_allclose(B[k], Bw, rtol=0, atol=1e-6 * np.abs(B[k]).max())
    r1, (A1, B1), ok2 = _loss.weighed_jacfwd(f, (0, 1))(uj, vj)
    assert bool(ok2)
    np.testing.assert_allclose(r1, r0[k], rtol=0, atol=1e-5 * np.abs(r0[k]).max())
    np.testing.assert_allclose(A1, Aw, rtol=0, atol=1e-6 * np.abs(Aw).max())


def test_nuisance_refinement_of_settled_windows_only_is_every_windows_bit_for_bit(selfmade,
                                                                                 monkeypatch):
    """fit_nuisance re-linearises only the windows whose last step helped (a failed window
    would take the very same step again): the result is that of stepping every window in
    every iteration, written out here."""
    from fit import _loss
    from fit import _optimise as O
    from fit._run import start_nuisance

    cfg = pj.load_config(str(selfmade["config"]))
    spec = parse_fit_spec(cfg)
    prep = prepare(spec, pj.load_dataset(spec.dataset))
    prob, start = build_problem(cfg, prep)
    u = jnp.asarray(prob.from_params(jnp.asarray(start * 1.02)))
    V0 = start_nuisance(prep.W_fit, spec.start_offsets)
    W = _loss.window_arrays(prep.W_fit)

    def every_window(V, iterations):
        V = np.array(V, dtype=float)
        r, _, B, _ = (np.asarray(x) for x in _loss.linearize(prob, u, jnp.asarray(V), W))
        cost = 0.5 * np.sum(r * r, axis=1)
        steps = 0
        for _ in range(iterations):
            BtB = np.einsum("kmp,kmq->kpq", B, B)
            D = np.maximum(np.einsum("kii->ki", BtB), 1e-30)
            M = O.psd_pinv(BtB + 1e-3 * np.einsum("ki,ij->kij", D, np.eye(BtB.shape[-1])))[0]
            Vn = V - np.einsum("kij,kj->ki", M, np.einsum("kmp,km->kp", B, r))
            rn, okn = (np.asarray(x) for x in _loss.residuals(prob, u, jnp.asarray(Vn), W))
            cn = 0.5 * np.sum(rn * rn, axis=1)
            better = okn & (cn < cost)
            before = float(np.sum(cost))
            V, cost = np.where(better[:, None], Vn, V), np.where(better, cn, cost)
            steps += 1
            if not better.any() or before - float(np.sum(cost)) <= O.NUISANCE_RTOL * before:
                break
            r, _, B, _ = (np.asarray(x) for x in _loss.linearize(prob, u, jnp.asarray(V), W))
        return V, steps

    sizes = []

    def counted(prob_, u_, V_, W_, *a):
        sizes.append(int(np.shape(V_)[0]))
        return _loss.residuals(prob_, u_, V_, W_, *a)

    for iterations in (1, 3, 20):
        want, steps = every_window(V0, iterations)
        monkeypatch.setattr(O, "residuals", counted)
        got = O.fit_nuisance(prob, u, V0, W, iterations=iterations)
        monkeypatch.setattr(O, "residuals", _loss.residuals)
        np.testing.assert_array_equal(got, want)
    assert steps > 1 and not np.array_equal(want, V0)  # the refinement did move
    assert min(sizes) < V0.shape[0]  # and settled windows were left out of later steps


def test_a_fitted_preten_beside_its_calibration_is_warned_of(tiny, tmp_path):
    """operating.calibrate_uplift sets PRETEN; fitting it too undoes the calibration."""
    import yaml

    from fit._fitting import FitInputs

    doc = json.loads(json.dumps(tiny["doc"]))
    cfg = tmp_path / "c.yaml"
    said = []
    for fitted in (False, True):
        if fitted:
            doc["fit"]["parameters"]["frame.PRETEN"] = {"bounds": [1000.0, 50000.0]}
        cfg.write_text(yaml.safe_dump(doc))
        FitInputs.load(str(cfg), warn=said.append)
        hits = [m for m in said if "frame.PRETEN is fitted" in m]
        assert len(hits) == (1 if fitted else 0), said
    assert "calibrate_uplift" in hits[0] and "90 N" in hits[0]


def test_figure_names_for_ids_that_cannot_name_a_file():
    """A run id with '/' (the dataset format allows any id) ran the whole fit, then failed
    writing its figure: no fitted.json."""
    from fit._report import figure_stems

    got = figure_stems(["f06", "a/b", "a_b", "run 1", "..", "F06", "x\0y"])
    assert got == {"f06": "f06", "a/b": "a_b", "a_b": "a_b-2", "run 1": "run_1", "..": "run",
                   "F06": "F06-2", "x\0y": "x_y"}


def test_k_h_is_bounded_by_the_stops_stiffness_and_each_parameter_named_once(tmp_path):
    """A config whose K_hstf (9 600 N/m) was barely above K_h let the fit run K_h to
    48 575 N/m, five times the stops' rate, without a word; a parameter listed twice was
    fitted once silently."""
    import yaml

    from fit._spec import parse_fit_spec
    from pantojax._config import find_config

    doc = yaml.safe_load(find_config("bs129.yaml").read_text())
    doc["head"]["K_hstf"]["value"] = 9600.0
    p = tmp_path / "soft.yaml"
    p.write_text(yaml.safe_dump(doc))
    spec = parse_fit_spec(pj.load_config(str(p)))
    assert spec.bounds["head.K_h"] == (1000.0, 9600.0)
    doc["fit"]["parameters"] = ["head.K_h", "head.K_h", "rig.m_red"]
    p.write_text(yaml.safe_dump(doc))
    with pytest.raises(pj.InputError, match="names head.K_h twice"):
        parse_fit_spec(pj.load_config(str(p)))
