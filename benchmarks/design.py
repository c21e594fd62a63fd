"""Validation of `python -m fit design`: predicted against empirical standard errors.

    python -m benchmarks.design [--draws N] [--duration-s S] [--json FILE] [--work DIR]
    python -m benchmarks.design --methods

The truth is the rig of `benchmarks/rigsim` (an independent simulator: it imports neither
pantojax nor fit), at its true values (configs/bs129.yaml's K_h, B_h, BRKWY, K_f, m_red
times rigsim's TRUTH_FACTORS) and friction-free. The benchmark's config is configs/bs129.yaml
with those values, the two Coulomb frictions 0 (as rigsim's case configs set them) and every
run fitted (no held-out split, so 1-20 Hz may be planned). `python -m fit design` on it
(design point = the configured values = the truth; its default noise) plans runs for a
budget equal to the thesis's 17-run sweep (17 runs of `--duration-s`). The plan's runs and
the sweep's (the shipped sweep's nominal frequencies and amplitudes) are then simulated by
rigsim, commanded as the plan states them (a sine from rest, or the plan's ram trace file;
`--settle-s` run-up before the recording), and recorded with white Gaussian noise: frame
20 um and head 15 um (the design's noise) and ram `--ram-noise-m` (10 um), which the fit
estimates and smooths as it does any recorded ram. Every noise draw is fitted by the fit
itself (`fit._run.prepare`, `run_lm`, started at the truth, start offsets and ram
smoothing as configured), and the standard deviation of the fitted values over draws is
compared with the predicted standard errors, and the two designs with each other; one
noise-free fit per design shows how far rigsim and the fit's model differ, in predicted
standard errors. `--methods` compares the two planning methods on random problems instead.
Results: benchmarks/README_design.md.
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

import numpy as np
import yaml

import pantojax as pj
from benchmarks import rigsim
from fit.__main__ import main as fit_main
from fit._run import build_problem, prepare, run_lm, short_name
from fit._spec import parse_fit_spec

ROOT = Path(__file__).resolve().parent.parent
RATE_HZ = 500.0
CHANNELS = ("ram_m", "frame_m", "head_rel_m")


def bench_config(tmp: Path) -> Path:
    """configs/bs129.yaml at the rig's truth: the fitted parameters' values are rigsim's
    true values (so the design's point and the fits' start are the truth), the two Coulomb
    frictions 0 as in the friction-free rig (as rigsim's case configs set them), every run
    fitted (no held-out split, so 1-20 Hz may be planned)."""
    doc = yaml.safe_load((ROOT / "configs" / "bs129.yaml").read_text())
    for key, v in rigsim.truth().items():
        sec, name = key.split(".")
        doc[sec][name]["value"] = float(v)
    doc["head"]["B_hc"]["value"] = 0.0
    doc["frame"]["B_bc"]["value"] = 0.0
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


# ---- the data maker: benchmarks/rigsim (imports neither pantojax nor fit) plus noise


def _command(run: dict, plan_dir: Path) -> dict:
    """A planned run's ram command as rigsim takes it: a sine from the start of the motion,
    or the plan's own ram trace file (t_s, ram_m from the start of the motion)."""
    if run["excitation"] == "sine":
        return {"sines": [(float(run["frequencies_hz"][0]), float(run["amplitude_m"]), 0.0)]}
    t, cols = pj.read_trace_csv(plan_dir / run["ram_trace"])
    return {"trace": (np.asarray(t), np.asarray(cols["ram_m"]))}


def make_clean(designs: dict, *, plan_dir: Path, settle_s: float) -> dict:
    """Noise-free records of every run of every design (rigsim, one integration): name ->
    list of {run, t, ch}, t from the end of the run-up."""
    rows = [(name, run) for name, runs in designs.items() for run in runs]
    dur = {run["duration_s"] for _, run in rows}
    if len(dur) != 1:
        raise ValueError(f"one run duration expected, got {sorted(dur)}")
    t, ch = rigsim.simulate_commanded(
        [_command(run, plan_dir) for _, run in rows],
        lead_s=settle_s,
        duration_s=dur.pop(),
        rate_hz=RATE_HZ,
    )
    out = {name: [] for name in designs}
    for i, (name, run) in enumerate(rows):
        out[name].append({"run": run, "t": t, "ch": {k: v[i] for k, v in ch.items()}})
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
        provenance="benchmarks/design.py: benchmarks/rigsim + white noise",
        operating_height_m=2.0,
        runs=tuple(runs),
    )


def fit_draws(cfg, spec, clean, sigma, truth, *, draws: int, seed: int, name: str):
    """Fitted values of every noise draw, each fit started at the truth."""
    vals, iters = [], []
    for d in range(draws):
        ds = noisy_dataset(clean, sigma, np.random.default_rng(seed + d), name)
        prep = prepare(spec, ds)
        prob, _ = build_problem(cfg, prep)
        res = run_lm(prob, truth, prep.W_fit, spec)
        p = np.asarray(prob.to_params(res.state.u))
        vals.append(p)
        iters.append(int(res.n_iterations))
        print(
            f"  {name} draw {d + 1}/{draws}: {res.n_iterations} it, "
            + " ".join(f"{x:.6g}" for x in p),
            file=sys.stderr,
            flush=True,
        )
    return np.asarray(vals), iters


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
        ram=sim.ram(sigma["ram_m"]),
    )
    names = [short_name(k) for k in spec.parameters]
    vals = [truth[k] for k in spec.parameters]
    S, Q, Qr = info.S.sum(0), info.Q.sum(0), info.Q_ram.sum(0)
    return (
        predicted(scatter(S, Q), names, vals)["stderr"],
        predicted(np.linalg.inv(S), names, vals)["stderr"],
        predicted(scatter(S, Q - Qr), names, vals)["stderr"],
    )


def predicted_plan_without_ram(doc, spec, truth) -> dict:
    """The plan's standard errors without the smoothed ram's share, from design.json's
    per-candidate information and shares."""
    from fit.design._identify import predicted
    from fit.design._information import scatter

    rows = doc["candidates"]["runs"]
    n = np.asarray([r["planned"] for r in rows], dtype=float)
    S = np.einsum("i,ipq->pq", n, np.asarray([r["information"] for r in rows]))
    Q = np.einsum("i,ipq->pq", n, np.asarray([r["start_noise_share"] for r in rows]))
    names = [short_name(k) for k in spec.parameters]
    return predicted(scatter(S, Q), names, [truth[k] for k in spec.parameters])["stderr"]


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


def run_design(cfg_path, tmp, a) -> tuple[dict, float]:
    """python -m fit design at the configured values (the truth) with its default noise
    (or the one already in `tmp`, with `--work`)."""
    done = tmp / "design" / "design.json"
    if done.exists():
        doc = json.loads(done.read_text())
        return doc, doc["wall_time_s"]
    t0 = time.perf_counter()
    doc = _quiet_main(
        [
            "design",
            "--config",
            str(cfg_path),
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
    start = np.asarray([truth[k] for k in keys])
    emp = {}
    designs = {n: r for n, r in (("plan", plan), ("sweep", sweep)) if n in a.designs}
    t0 = time.perf_counter()
    cache = tmp / f"clean-{'-'.join(designs)}.npz"
    held = [
        p for p in sorted(tmp.glob("clean-*.npz")) if set(designs) <= set(p.stem[6:].split("-"))
    ]
    if held:
        z = np.load(held[0])
        cleans = {
            n: [
                {"run": run, "t": z["t"], "ch": {k: z[f"{n}.{k}"][i] for k in CHANNELS}}
                for i, run in enumerate(runs)
            ]
            for n, runs in designs.items()
        }
    else:
        cleans = make_clean(designs, plan_dir=tmp / "design", settle_s=a.settle_s)
        arrays = {"t": cleans[next(iter(designs))][0]["t"]}
        for n, rows in cleans.items():
            arrays |= {f"{n}.{k}": np.stack([r["ch"][k] for r in rows]) for k in CHANNELS}
        np.savez(cache, **arrays)
    emp["rigsim_wall_s"] = time.perf_counter() - t0
    print(f"rigsim: {emp['rigsim_wall_s']:.0f} s", file=sys.stderr, flush=True)
    for name in designs:
        clean = cleans[name]
        t0 = time.perf_counter()
        v, iters = fit_draws(cfg, spec, clean, sigma, start, draws=a.draws, seed=a.seed, name=name)
        emp[name + "_iterations"] = iters
        v0 = fit_draws(
            cfg,
            spec,
            clean,
            {k: 0.0 for k in sigma},
            start,
            draws=1,
            seed=0,
            name=name + " noise-free",
        )[0][0]
        emp[name + "_noise_free_offset_in_stderr"] = {
            n: float((v0[i] - start[i]) / pred[name][n]) for i, n in enumerate(names)
        }
        emp[name] = {n: float(np.std(v[:, i], ddof=1)) for i, n in enumerate(names)}
        emp[name + "_values"] = v.tolist()
        emp[name + "_fits_wall_s"] = time.perf_counter() - t0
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
    ap.add_argument(
        "--ram-noise-m",
        type=float,
        default=1e-5,
        help="white noise of the recorded ram, m (the fit smooths it; default 10 um)",
    )
    ap.add_argument("--designs", default="plan,sweep", help="which designs to draw")
    ap.add_argument("--json", metavar="FILE", help="write the results (new file)")
    ap.add_argument(
        "--work",
        metavar="DIR",
        help="keep the design and the noise-free records here, and reuse those it holds",
    )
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
    if a.work:
        tmp = Path(a.work)
        tmp.mkdir(parents=True, exist_ok=True)
    else:
        tmp = Path(tempfile.mkdtemp(prefix="bench-design-"))
    print(f"work folder: {tmp}", file=sys.stderr, flush=True)
    truth = rigsim.truth()
    cfg_path = bench_config(tmp)
    cfg = pj.load_config(str(cfg_path))
    spec = parse_fit_spec(cfg)
    keys = list(spec.parameters)
    names = [short_name(k) for k in keys]
    doc, t_design = run_design(cfg_path, tmp, a)
    sigma = doc["point"]["noise_m"]
    plan = yaml.safe_load((tmp / "design" / "plan.yaml").read_text())["runs"]
    sweep = sweep_runs(a.duration_s)
    print(f"design: {t_design:.0f} s; plan {len(plan)} runs; noise {sigma}", file=sys.stderr)
    if abs(sigma["ram_m"] - a.ram_noise_m) > 1e-12:
        raise SystemExit(f"the design assumed ram noise {sigma['ram_m']:g} m; use that")
    sw, sw_white, sw_noram = predicted_sweep(cfg, spec, sweep, sigma, truth, a.settle_s)
    pred = {"plan": doc["plan"]["predicted"]["stderr"], "sweep": sw}
    pred_white = {"plan": doc["plan"]["predicted_white"]["stderr"], "sweep": sw_white}
    pred_noram = {"plan": predicted_plan_without_ram(doc, spec, truth), "sweep": sw_noram}
    noise = dict(sigma, ram_m=a.ram_noise_m)
    emp = empirical(cfg, spec, truth, noise, pred, plan, sweep, tmp, a)
    out = {
        "draws": a.draws,
        "duration_s": a.duration_s,
        "budget_s": 17 * a.duration_s,
        "design_wall_s": t_design,
        "truth": truth,
        "noise_m": noise,
        "plan_runs": [r["id"] for r in plan],
        "method_comparison": doc["method_comparison"],
        "predicted": pred,
        "predicted_white_noise_only": pred_white,
        "predicted_without_ram_share": pred_noram,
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
