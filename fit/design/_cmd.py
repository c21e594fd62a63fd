"""`python -m fit design`: the next rig runs to make, and the standard errors they give."""

import json
import sys
import time
from pathlib import Path

import numpy as np

from pantojax import InputError, load_config, load_dataset

from .._run import prepare, short_name
from .._spec import parse_fit_spec
from ._candidates import DEFAULT_AMPLITUDES_M, candidates
from ._identify import fixers_from, identifiability, predicted
from ._information import (
    design_problem,
    in_hand_information,
    run_information,
    simulate_candidates,
)
from ._inputs import check_options, check_out, design_point, effect_names
from ._output import figure, plan_document, planned_runs, write_folder
from ._plan import best_plan

HELP = (
    "Plan the next rig runs: candidate sine, multi-sine and chirp ram runs the rig can drive,"
    " each simulated at the fitted (or configured) parameters; the Fisher information of the"
    " fit's windowed residuals (forward-mode Jacobians, sensor-noise weighted, each window's"
    " initial rates profiled out as the fit does); the runs that maximise log det within the"
    " test-time budget. Writes plan.yaml, design.json and design.png into a new folder."
)
DEFAULT_BUDGET_S = 340.0  # the thesis's sweep: 17 runs of 20 s


def build(p) -> None:
    p.add_argument(
        "--config",
        default="bs129.yaml",
        help="config file; a bare name is looked up in ./ then configs/",
    )
    p.add_argument("--data", metavar="DIR", help="dataset in hand (overrides fit.dataset)")
    p.add_argument(
        "--fitted",
        metavar="FILE",
        help="fitted.json: design at its values, noise from its residuals",
    )
    p.add_argument(
        "--budget-s",
        type=float,
        default=DEFAULT_BUDGET_S,
        help="total recorded test time of the plan, s (default: %(default)g)",
    )
    p.add_argument(
        "--frequencies",
        type=float,
        nargs="+",
        metavar="HZ",
        help="sine frequencies, Hz (default: 1, 2, ..., 20)",
    )
    p.add_argument(
        "--amplitudes",
        type=float,
        nargs="+",
        metavar="M",
        default=list(DEFAULT_AMPLITUDES_M),
        help="ram amplitudes, m (default: %(default)s)",
    )
    p.add_argument(
        "--durations-s",
        type=float,
        nargs="+",
        metavar="S",
        default=[20.0],
        help="run durations, s (default: %(default)s)",
    )
    p.add_argument(
        "--settle-s",
        type=float,
        default=3.0,
        help="run-up before recording starts, s (default: %(default)g)",
    )
    p.add_argument(
        "--include-heldout",
        action="store_true",
        help="also plan frequencies the config's split holds out of the fit",
    )
    p.add_argument(
        "--augment",
        action="store_true",
        help="plan on top of the data in hand (default: a fresh campaign)",
    )
    p.add_argument(
        "--effects",
        metavar="NAMES",
        help="comma-separated catalogue effects: detectability by the score test",
    )
    p.add_argument(
        "--size",
        type=float,
        default=0.01,
        help="family-wise size of the score test (default: %(default)g)",
    )
    p.add_argument("--out", metavar="DIR", help="design folder (new; default: under fit.output)")
    p.add_argument("--json", action="store_true", help="print design.json only")
    p.add_argument("--quiet", action="store_true", help="no progress lines")


def _out_dir(args, spec, cfg) -> Path:
    if args.out:
        return Path(args.out)
    stem = f"design-{Path(cfg.path).stem}"
    d, i = spec.output / stem, 2
    while d.exists():
        d, i = spec.output / f"{stem}-{i}", i + 1
    return d


def run(args) -> int:
    t0 = time.perf_counter()

    def log(msg):
        if not args.quiet:
            print(msg, file=sys.stderr, flush=True)

    cfg = load_config(args.config)
    spec = parse_fit_spec(cfg, dataset_override=args.data)
    grid = check_options(args, spec)
    check_out(args.out)
    if not (0 < args.size < 1):
        raise InputError(f"must lie in (0, 1), got {args.size:g}", where="--size")
    if not args.settle_s >= 0:
        raise InputError(f"must be >= 0 s, got {args.settle_s:g}", where="--settle-s")
    out = _out_dir(args, spec, cfg)
    ds = load_dataset(spec.dataset)
    point = design_point(args, spec, ds)
    prob, u = design_problem(cfg, spec, point, height=float(ds.operating_height_m))
    names = [short_name(k) for k in spec.parameters]
    values = [point.values[k] for k in spec.parameters]

    cands = candidates(grid, fit_role=None if args.include_heldout else spec.role)
    rate = spec.rate_hz or float(min(r.sample_rate_hz for r in ds.runs))
    log(f"simulating {len(cands)} candidate runs ...")
    sim = simulate_candidates(prob, u, cands, spec, rate_hz=rate, settle_s=args.settle_s)
    if not sim.kept:
        raise InputError(
            "no candidate run could be simulated within the sensors' ranges;"
            " try smaller --amplitudes",
            where="--amplitudes",
        )
    log(f"information of {len(sim.kept)} candidates ({sim.W.n_windows} windows) ...")
    info_c = _checked(run_information, prob, u, sim.V, sim.W)
    cost = np.asarray([cands[i].duration_s for i in sim.kept])
    if cost.min() > args.budget_s:
        raise InputError(
            f"impossible budget: no candidate run fits in {args.budget_s:g} s", where="--budget-s"
        )
    log(f"data in hand: {ds.name} ...")
    prep = prepare(spec, ds)
    info_h = _checked(in_hand_information, prob, u, prep.W_fit)
    plan, table = best_plan(
        info_c, cost, args.budget_s, base=info_h.sum(0) if args.augment else None
    )
    log(f"plan: {int(plan.counts.sum())} runs, {plan.seconds:g} s ({table['chosen']})")
    doc = _document(
        args,
        spec,
        cfg,
        ds,
        point,
        names,
        values,
        cands,
        sim,
        info_c,
        cost,
        prep,
        info_h,
        plan,
        table,
    )
    if args.effects:
        from ._detect import detectability

        doc["effects"] = detectability(
            effect_names(args.effects), prob, u, sim, plan.counts, prep, args.size, rate, log
        )
    runs = planned_runs(cands, sim.kept, plan.counts, spec)
    plan_doc = plan_document(
        runs,
        config=cfg.path,
        height=float(ds.operating_height_m),
        spec=spec,
        settle_s=args.settle_s,
        doc=doc,
    )
    doc["wall_time_s"] = time.perf_counter() - t0
    doc["output"] = str(out)
    rows = {
        k: doc[k]["predicted"]["relative_stderr"] for k in ("in_hand", "plan", "in_hand_plus_plan")
    }
    write_folder(
        out,
        plan=plan_doc,
        runs=runs,
        doc=doc,
        figure=lambda p: figure(
            p, names=names, rows=rows, cand_table=doc["candidates"]["runs"], plan_counts=plan.counts
        ),
    )
    if args.json:
        json.dump(doc, sys.stdout, indent=2, allow_nan=False)
        sys.stdout.write("\n")
    else:
        print("\n".join(_summary(doc, names)))
        print(f"\nwrote {out}/plan.yaml, design.json, design.png ({doc['wall_time_s']:.0f} s)")
    return 0


def _checked(fn, *a):
    try:
        return fn(*a)
    except RuntimeError as e:
        raise InputError(f"{e} at the design point; check the parameters", where="--fitted")


def _report(info, names, values, fix):
    return {
        "predicted": predicted(info, names, values),
        "identifiability": identifiability(info, names, fixers=fix),
    }


def _document(
    args, spec, cfg, ds, point, names, values, cands, sim, info_c, cost, prep, info_h, plan, table
):
    labels = [cands[i].label for i in sim.kept]
    fix = fixers_from(info_c, cost, labels)
    I_plan = np.einsum("i,ipq->pq", plan.counts, info_c)
    I_hand = info_h.sum(0)
    weak = identifiability(I_plan + I_hand, names)["combinations"][0]["vector"]
    v = np.asarray([weak[n] for n in names])
    cand_rows = []
    for j, i in enumerate(sim.kept):
        c = cands[i]
        cand_rows.append(
            {
                "label": c.label,
                "kind": c.kind,
                "frequencies_hz": list(c.frequencies_hz),
                "amplitude_m": c.amplitude_m,
                "duration_s": c.duration_s,
                "planned": int(plan.counts[j]),
                "logdet": float(np.linalg.slogdet(info_c[j])[1]),
                "weak_info_per_s": float(v @ info_c[j] @ v / cost[j]),
                "peak_m": sim.peak_m[i],
                "information": np.round(info_c[j], 9).tolist(),
            }
        )
    return {
        "format": "pantojax-design/1",
        "config": cfg.path,
        "parameters": {
            n: {"key": k, "value": x, "unit": spec.units[k]}
            for n, k, x in zip(names, spec.parameters, values)
        },
        "point": {
            "values": point.source["values"],
            "noise_m": point.sigma_m,
            "noise_source": point.source["noise"],
        },
        "budget_s": args.budget_s,
        "objective": "log det of the information of the fitted parameters (log-parameters)"
        + (", added to the data in hand" if args.augment else ", plan alone"),
        "method_comparison": table,
        "plan": {
            "seconds": plan.seconds,
            "runs": [r for r in cand_rows if r["planned"]],
            **_report(I_plan, names, values, fix),
        },
        "in_hand": {
            "dataset": str(spec.dataset),
            "runs": [
                {"id": rid, "information": np.round(m, 9).tolist()}
                for rid, m in zip(prep.fit_ids, info_h)
            ],
            **_report(I_hand, names, values, fix),
        },
        "in_hand_plus_plan": _report(I_hand + I_plan, names, values, fix),
        "candidates": {
            "count": len(cands),
            "simulated": len(sim.kept),
            "dropped": [{"label": cands[i].label, "why": w} for i, w in sim.dropped.items()],
            "runs": cand_rows,
        },
        "windows": {
            "length_s": spec.window_s,
            "per_run": spec.windows_per_run,
            "skip_s": spec.skip_s,
            "run_up_s": args.settle_s,
            "channels": list(spec.channels),
        },
        "notes": {
            "information": "forward-mode Jacobians of the fit's windowed residuals over the"
            " sensor noise; each window's initial rates profiled out by the fit's Schur"
            " complement; in log-parameters (relative errors)",
            "stderr": "predicted standard errors: the square roots of the inverse"
            " information's diagonal (linearised, white Gaussian noise, model right)",
        },
    }


def _summary(doc, names) -> list:
    lines = [
        f"noise: {doc['point']['noise_source']}",
        f"plan ({doc['method_comparison']['chosen']}, {doc['plan']['seconds']:g} s):",
    ]
    for r in doc["plan"]["runs"]:
        lines.append(f"  {r['planned']} x {r['label']}")
    lines.append(f"\n{'parameter':10s} {'in hand':>12s} {'plan':>12s} {'both':>12s}  (stderr)")
    for n in names:
        row = [doc[k]["predicted"]["stderr"][n] for k in ("in_hand", "plan", "in_hand_plus_plan")]
        lines.append(f"{n:10s} " + " ".join(f"{x:12.4g}" for x in row))
    lines.append("")
    lines += [doc[k]["identifiability"]["summary"] for k in ("in_hand", "plan")]
    return lines
