"""Validation of `python -m fit design`: predicted against empirical standard errors.

    python -m benchmarks.design [--draws N] [--duration-s S] [--json FILE] [--methods]

The shipped model: `python -m fit` on configs/bs129.yaml and the shipped bs129-sweep gives
the design point (its fitted values) and the noise (its residuals). With every run fitted (a
copy of the config without the held-out split), `python -m fit design --fitted` plans runs
for a budget equal to the thesis's 17-run sweep (17 runs of `--duration-s`). Both the plan
and the sweep (the shipped sweep's nominal frequencies and amplitudes) are then made by this
file's own data maker: pantojax's simulator at tight tolerances, at the fitted values,
driven from rest through the run-up by the ram as the recorder samples it (an ideal sine,
or the plan's own ram trace file), with white Gaussian noise of the design's noise added to
the two response channels (the ram is recorded noise-free: the design takes it as known).
The data maker shares no code with the design modules (`fit.design`); it does share the
model, which is what the information calculation is about. Every noise draw is fitted by the
fit itself (`fit._run.prepare`, `run_lm`, started at the truth), and the standard deviation
of the fitted values over draws is compared with the predicted standard errors, and the two
designs with each other; one noise-free fit per design checks that the data and the fit's
model agree to well below the noise. `--methods` compares the two planning methods on
random problems instead. Results: benchmarks/README_design.md.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import math
import statistics
import sys
import tempfile
import time
from pathlib import Path

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import yaml

import pantojax as pj
from fit.__main__ import main as fit_main
from fit._run import build_problem, prepare, run_lm, short_name
from fit._spec import parse_fit_spec
from pantojax import leaf_getter

ROOT = Path(__file__).resolve().parent.parent
RATE_HZ = 500.0


def bench_config(tmp: Path) -> Path:
    doc = yaml.safe_load((ROOT / "configs" / "bs129.yaml").read_text())
    doc["fit"]["dataset"] = str(ROOT / "datasets" / "bs129-sweep")
    doc["fit"]["split"] = {"heldout_hz": [], "fit_max_hz": 25.0}
    doc["fit"]["output"] = str(tmp / "results")
    p = tmp / "bench.yaml"
    p.write_text(yaml.safe_dump(doc, sort_keys=False))
    return p


def sweep_runs(duration_s: float) -> list[dict]:
    man = yaml.safe_load((ROOT / "datasets" / "bs129-sweep" / "manifest.yaml").read_text())
    return [
        {
            "id": r["id"],
            "excitation": "sine",
            "frequency_hz": float(r["frequency_hz"]),
            "frequencies_hz": [float(r["frequency_hz"])],
            "amplitude_m": float(r["amplitude_m"]),
            "duration_s": duration_s,
        }
        for r in man["runs"]
    ]


# ---- the data maker (pantojax's simulator plus noise; nothing from fit.design)

TIGHT = pj.SolverOptions(rtol=1e-9, atol=1e-12, max_steps=4_000_000)


def _ram_samples(run: dict, plan_dir: Path, ts: np.ndarray) -> np.ndarray:
    """The ram as the recorder samples it (the fit drives the model with that record)."""
    if run["excitation"] == "sine":
        return run["amplitude_m"] * np.sin(2 * np.pi * run["frequencies_hz"][0] * ts)
    t, cols = pj.read_trace_csv(plan_dir / run["ram_trace"])
    return np.interp(ts, t, cols["ram_m"])


def make_clean(runs, model, *, plan_dir: Path, settle_s: float) -> list[dict]:
    """Noise-free records of every run (tight tolerances, driven by the sampled ram from
    rest): t from the end of the run-up."""
    out = []
    for run in runs:
        ts = np.arange(int(round((settle_s + run["duration_s"]) * RATE_HZ)) + 1) / RATE_HZ
        ram = _ram_samples(run, plan_dir, ts)
        sim = pj.simulate(
            model, pj.RamLoad(pj.trace(ts, ram)), height=2.0, ts=ts, options=TIGHT, name=run["id"]
        )
        rec = ts >= settle_s - 1e-9
        ch = {k: np.asarray(sim.channels[k])[rec] for k in ("frame_m", "head_rel_m")}
        ch["ram_m"] = ram[rec]
        out.append({"run": run, "t": ts[rec] - ts[rec][0], "ch": ch})
    return out


def noisy_dataset(clean, sigma, rng, name) -> pj.Dataset:
    runs = []
    for c in clean:
        ch = dict(c["ch"])
        for k, s in sigma.items():
            ch[k] = ch[k] + rng.normal(0.0, s, ch[k].shape)
        r = c["run"]
        runs.append(
            pj.Run(
                id=r["id"],
                file=None,
                frequency_hz=r["frequency_hz"],
                amplitude_m=r["amplitude_m"],
                t_s=c["t"],
                channels=ch,
            )
        )
    return pj.Dataset(
        name=name,
        description="benchmark draw",
        synthetic=True,
        provenance="benchmarks/design.py: pantojax simulator + white noise",
        operating_height_m=2.0,
        runs=tuple(runs),
    )


def fit_draws(cfg, spec, clean, sigma, truth, *, draws: int, seed: int, name: str):
    """Fitted values of every noise draw, each fit started at the truth."""
    vals = []
    for d in range(draws):
        ds = noisy_dataset(clean, sigma, np.random.default_rng(seed + d), name)
        prep = prepare(spec, ds)
        prob, _ = build_problem(cfg, prep)
        res = run_lm(prob, truth, prep.W_fit, spec)
        p = np.asarray(prob.to_params(res.state.u))
        vals.append(p)
        print(
            f"  {name} draw {d + 1}/{draws}: {res.n_iterations} it, "
            + " ".join(f"{x:.6g}" for x in p),
            file=sys.stderr,
            flush=True,
        )
    return np.asarray(vals)


# ---- predictions


def predicted_sweep(cfg, spec, runs, sigma, truth, settle_s):
    """The design code's prediction for the sweep (the thing under test)."""
    from fit.design._candidates import Candidate
    from fit.design._identify import predicted
    from fit.design._information import (
        Point,
        design_problem,
        run_information,
        scatter,
        simulate_candidates,
    )

    point = Point(dict(truth), sigma, {})
    prob, u = design_problem(cfg, spec, point, height=2.0)
    cands = [
        Candidate("sine", (r["frequency_hz"],), r["amplitude_m"], r["duration_s"]) for r in runs
    ]
    sim = simulate_candidates(prob, u, cands, spec, rate_hz=RATE_HZ, settle_s=settle_s)
    assert len(sim.kept) == len(cands), sim.dropped
    info = run_information(
        prob,
        u,
        sim.V,
        sim.W,
        (sigma["frame_m"], sigma["head_rel_m"]),
        offsets=spec.start_offsets,
    )
    names = [short_name(k) for k in spec.parameters]
    vals = [truth[k] for k in spec.parameters]
    S, Q = info.S.sum(0), info.Q.sum(0)
    return (
        predicted(scatter(S, Q), names, vals)["stderr"],
        predicted(np.linalg.inv(S), names, vals)["stderr"],
    )


def ratio_ci(n: int) -> tuple[float, float]:
    """95 % range of (sample std / true std) for n normal draws (chi-square, n-1 dof)."""
    nd = statistics.NormalDist()
    k = n - 1

    def q(p):  # Wilson-Hilferty chi-square quantile
        z = nd.inv_cdf(p)
        return k * (1 - 2 / (9 * k) + z * math.sqrt(2 / (9 * k))) ** 3

    return math.sqrt(q(0.025) / k), math.sqrt(q(0.975) / k)


def _quiet_main(argv) -> dict | None:
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = fit_main(argv)
    assert rc == 0, f"{argv[:1]} failed"
    return json.loads(buf.getvalue()) if "--json" in argv else None


def shipped_fit(tmp: Path) -> tuple[Path, dict]:
    """python -m fit on the shipped config and data: the design point and its noise."""
    out = tmp / "fit"
    _quiet_main(["--config", "bs129.yaml", "--out", str(out), "--no-figures", "--quiet"])
    doc = json.loads((out / "fitted.json").read_text())
    return out / "fitted.json", {e["key"]: e["value"] for e in doc["parameters"].values()}


def run_design(cfg_path, fitted, tmp, a) -> tuple[dict, float]:
    t0 = time.perf_counter()
    doc = _quiet_main(
        [
            "design",
            "--config",
            str(cfg_path),
            "--fitted",
            str(fitted),
            "--out",
            str(tmp / "design"),
            "--budget-s",
            f"{17 * a.duration_s:g}",
            "--durations-s",
            f"{a.duration_s:g}",
            "--settle-s",
            f"{a.settle_s:g}",
            "--json",
            "--quiet",
        ]
    )
    return doc, time.perf_counter() - t0


def truth_model(cfg, values):
    m = cfg.model
    for k, v in values.items():
        m = eqx.tree_at(leaf_getter(k), m, jnp.asarray(v))
    return m


def compare(names, keys, truth, pred, emp, draws) -> dict:
    lo, hi = ratio_ci(draws) if draws >= 5 else (math.nan, math.nan)
    rel_plan = {n: pred["plan"][n] / truth[k] for n, k in zip(names, keys)}
    worst = max(rel_plan, key=rel_plan.get)
    return {
        "ratio_empirical_over_predicted": {
            d: {n: emp[d][n] / pred[d][n] for n in names} for d in ("plan", "sweep")
        },
        "ratio_95_range_if_exact": [lo, hi],
        "worst_plan_parameter": worst,
        "worst_plan_over_sweep": {
            "predicted": pred["plan"][worst] / pred["sweep"][worst],
            "empirical": emp["plan"][worst] / emp["sweep"][worst],
        },
    }


def methods(n_problems: int = 60) -> dict:
    """Exchange against rounded relaxation on random problems (P = 5, 40 candidates of 5,
    10 or 20 s, budgets of 40, 100 or 340 s, every second one with a start-noise share Q)."""
    from fit.design._plan import best_plan

    rows = []
    for seed in range(n_problems):
        rng = np.random.default_rng(seed)
        X = rng.normal(size=(40, 2, 5)) * rng.uniform(0.1, 3, size=(40, 1, 5))
        Y = rng.normal(size=(40, 2, 5)) * 0.5
        S, Q = np.einsum("nkp,nkq->npq", X, X), np.einsum("nkp,nkq->npq", Y, Y)
        cost = rng.choice([5.0, 10.0, 20.0], size=40)
        budget = float(rng.choice([40.0, 100.0, 340.0]))
        _, t = best_plan(S, cost, budget, q=Q if seed % 2 else None)
        rows.append([t[m]["criterion"] for m in ("exchange", "relaxation", "relaxation+exchange")])
    r = np.asarray(rows)
    d = r[:, 0] - r[:, 1]
    return {
        "problems": n_problems,
        "exchange_better": int((d > 1e-9).sum()),
        "equal": int((np.abs(d) <= 1e-9).sum()),
        "relaxation_better": int((d < -1e-9).sum()),
        "exchange_minus_relaxation": {
            "mean": float(d.mean()),
            "min": float(d.min()),
            "max": float(d.max()),
        },
        "combined_beats_both": int((r[:, 2] > np.maximum(r[:, 0], r[:, 1]) + 1e-9).sum()),
    }


def empirical(cfg, spec, truth, sigma, pred, plan, sweep, tmp, a) -> dict:
    """Standard deviation over noise draws of the fitted values, per design; the mean
    offset from the truth; the noise-free fit's offset in predicted standard errors."""
    keys = list(spec.parameters)
    names = [short_name(k) for k in keys]
    model = truth_model(cfg, truth)
    start = np.asarray([truth[k] for k in keys])
    emp = {}
    for name, runs in (("plan", plan), ("sweep", sweep)):
        if name not in a.designs:
            continue
        clean = make_clean(runs, model, plan_dir=tmp / "design", settle_s=a.settle_s)
        v = fit_draws(cfg, spec, clean, sigma, start, draws=a.draws, seed=a.seed, name=name)
        v0 = fit_draws(
            cfg,
            spec,
            clean,
            {k: 0.0 for k in sigma},
            start,
            draws=1,
            seed=0,
            name=name + " noise-free",
        )[0]
        emp[name + "_noise_free_offset_in_stderr"] = {
            n: float((v0[i] - start[i]) / pred[name][n]) for i, n in enumerate(names)
        }
        emp[name] = {n: float(np.std(v[:, i], ddof=1)) for i, n in enumerate(names)}
        emp[name + "_values"] = v.tolist()
        emp[name + "_mean_minus_truth"] = {
            n: float(np.mean(v[:, i]) - start[i]) for i, n in enumerate(names)
        }
    return emp


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m benchmarks.design",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("--draws", type=int, default=20)
    ap.add_argument("--duration-s", type=float, default=20.0)
    ap.add_argument("--settle-s", type=float, default=3.0)
    ap.add_argument("--seed", type=int, default=1400, help="noise seed of the first draw")
    ap.add_argument("--designs", default="plan,sweep", help="which designs to draw")
    ap.add_argument("--json", metavar="FILE", help="write the results (new file)")
    ap.add_argument(
        "--methods",
        action="store_true",
        help="only compare the planning methods on random problems (seconds)",
    )
    a = ap.parse_args(argv)
    if a.methods:
        print(json.dumps(methods(), indent=2))
        return 0
    if a.json and Path(a.json).exists():
        ap.error(f"{a.json} exists")
    t0 = time.perf_counter()
    tmp = Path(tempfile.mkdtemp(prefix="bench-design-"))
    fitted, truth = shipped_fit(tmp)
    cfg_path = bench_config(tmp)
    cfg = pj.load_config(str(cfg_path))
    spec = parse_fit_spec(cfg)
    keys = list(spec.parameters)
    names = [short_name(k) for k in keys]
    doc, t_design = run_design(cfg_path, fitted, tmp, a)
    sigma = doc["point"]["noise_m"]
    plan = yaml.safe_load((tmp / "design" / "plan.yaml").read_text())["runs"]
    sweep = sweep_runs(a.duration_s)
    print(f"design: {t_design:.0f} s; plan {len(plan)} runs; noise {sigma}", file=sys.stderr)
    sw, sw_white = predicted_sweep(cfg, spec, sweep, sigma, truth, a.settle_s)
    pred = {"plan": doc["plan"]["predicted"]["stderr"], "sweep": sw}
    pred_white = {"plan": doc["plan"]["predicted_white"]["stderr"], "sweep": sw_white}
    emp = empirical(cfg, spec, truth, sigma, pred, plan, sweep, tmp, a)
    out = {
        "draws": a.draws,
        "duration_s": a.duration_s,
        "budget_s": 17 * a.duration_s,
        "design_wall_s": t_design,
        "truth": truth,
        "noise_m": sigma,
        "plan_runs": [r["id"] for r in plan],
        "method_comparison": doc["method_comparison"],
        "predicted": pred,
        "predicted_white_noise_only": pred_white,
        "empirical": emp,
        **(
            compare(names, keys, truth, pred, emp, a.draws)
            if "plan" in emp and "sweep" in emp
            else {}
        ),
        "wall_s": time.perf_counter() - t0,
    }
    text = json.dumps(out, indent=2)
    print(text)
    if a.json:
        Path(a.json).write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
