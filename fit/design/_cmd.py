"""`python -m fit design`: the next rig runs to make, and the standard errors they give."""

import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

from pantojax import InputError, load_config, load_dataset
from pantojax.cli import emit_json

from .. import _artefacts
from .._checks import check_height
from .._run import prepare, short_name
from .._spec import parse_fit_spec
from ..diagnose.baseline import fitted_elsewhere
from ._candidates import DEFAULT_AMPLITUDES_M, candidates
from ._identify import fixers_from, identifiability, predicted
from ._information import (
    design_problem,
    in_hand_information,
    run_information,
    scatter,
    simulate_candidates,
)
from ._inputs import DEFAULT_SIGMA_M, check_options, check_out, design_point, effect_names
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
START_CHANNELS = ("frame_m", "head_rel_m")  # the measured start positions of every window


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


@dataclasses.dataclass
class _Run:
    """What one design call has found so far (filled in by the steps of `run`)."""

    cfg: object
    spec: object
    ds: object
    point: object
    prob: object
    u: np.ndarray
    rate: float
    start_sigma: tuple = ()
    names: list = dataclasses.field(default_factory=list)
    values: list = dataclasses.field(default_factory=list)
    cands: list = dataclasses.field(default_factory=list)
    sim: object = None
    info_c: object = None  # Information of the simulated candidates
    cost: np.ndarray = None
    prep: object = None
    artefacts: object = None  # fit._artefacts.Artefacts of the data in hand
    info_h: object = None  # Information of the data in hand's runs

    @property
    def ram_directions(self):
        """The smoothed ram's error directions of the candidates, where the fit smooths a
        sine's ram periodically (`auto`, `periodic`); else None (no ram share)."""
        if self.spec.ram_smoothing not in ("auto", "periodic"):
            return None
        return self.sim.ram(self.point.sigma_m["ram_m"])

    @property
    def nuisance(self) -> dict:
        """The fit's nuisance, as the information must profile it."""
        return {"offsets": bool(self.spec.start_offsets)}


def _setup(args):
    """Every check before any simulation; then the design point and problem."""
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
    # the plan is simulated at the dataset's height: one the linkage reaches and holds
    check_height(cfg, ds, lambda m: print(m, file=sys.stderr))
    if args.fitted and (note := fitted_elsewhere(args.fitted, ds)):
        print(note, file=sys.stderr)
    point = design_point(args, spec, ds)
    prob, u = design_problem(cfg, spec, point, height=float(ds.operating_height_m))
    st = _Run(
        cfg, spec, ds, point, prob, u, spec.rate_hz or float(min(r.sample_rate_hz for r in ds.runs))
    )
    st.start_sigma = tuple(point.sigma_m.get(c, DEFAULT_SIGMA_M[c]) for c in START_CHANNELS)
    st.names = [short_name(k) for k in spec.parameters]
    st.values = [point.values[k] for k in spec.parameters]
    st.cands = candidates(grid, fit_role=None if args.include_heldout else spec.role)
    return st, out


def _in_hand(st: _Run, log) -> None:
    """The data in hand as the fit sees it: the recorder's artefacts found and taken out of
    the records as the main job does (`fit.artefacts`, fit/_artefacts.py). Where the
    records drift, the fit compares each window up to a constant per channel; the design's
    information (of the data in hand and of the planned runs, recorded by the same
    recorder) profiles those constants out with it."""
    arte, ds = _artefacts.from_records(st.spec, st.ds)
    st.artefacts, st.prep = _artefacts.with_recorder(arte, prepare(st.spec, ds))
    for note in st.artefacts.lines_of_text():
        log(f"data in hand: {note}")
    if st.artefacts.free_offsets:
        st.prob = dataclasses.replace(st.prob, free_offsets=True)


def _informations(st: _Run, args, log) -> None:
    """The candidates simulated and their information; the data in hand's."""
    log(f"data in hand: {st.ds.name} ...")
    _in_hand(st, log)
    log(f"simulating {len(st.cands)} candidate runs ...")
    st.sim = simulate_candidates(
        st.prob, st.u, st.cands, st.spec, rate_hz=st.rate, settle_s=args.settle_s
    )
    if not st.sim.kept:
        raise InputError(
            "no candidate run could be simulated within the sensors' ranges;"
            " try smaller --amplitudes",
            where="--amplitudes",
        )
    log(f"information of {len(st.sim.kept)} candidates ({st.sim.W.n_windows} windows) ...")
    st.info_c = _checked(
        run_information,
        st.prob,
        st.u,
        st.sim.V,
        st.sim.W,
        st.start_sigma,
        ram=st.ram_directions,
        **st.nuisance,
    )
    st.cost = np.asarray([st.cands[i].duration_s for i in st.sim.kept])
    if st.cost.min() > args.budget_s:
        raise InputError(
            f"impossible budget: no candidate run fits in {args.budget_s:g} s", where="--budget-s"
        )
    st.info_h = _checked(
        in_hand_information, st.prob, st.u, st.prep.W_fit, st.start_sigma, **st.nuisance
    )


def run(args) -> int:
    t0 = time.perf_counter()

    def log(msg):
        if not args.quiet:
            print(msg, file=sys.stderr, flush=True)

    st, out = _setup(args)
    _informations(st, args, log)
    hand = {"base": st.info_h.S.sum(0), "base_q": st.info_h.Q.sum(0)} if args.augment else {}
    plan, table = best_plan(st.info_c.S, st.cost, args.budget_s, q=st.info_c.Q, **hand)
    log(f"plan: {int(plan.counts.sum())} runs, {plan.seconds:g} s ({table['chosen']})")
    doc = _document(args, st, plan, table)
    if args.effects:
        from ._detect import detectability

        doc["effects"] = detectability(
            effect_names(args.effects),
            prob=st.prob,
            u=st.u,
            sim=st.sim,
            counts=plan.counts,
            prep=st.prep,
            size=args.size,
            rate=st.rate,
            log=log,
        )
    runs = planned_runs(st.cands, st.sim.kept, plan.counts, st.spec)
    plan_doc = plan_document(
        runs,
        config=st.cfg.path,
        height=float(st.ds.operating_height_m),
        spec=st.spec,
        settle_s=args.settle_s,
        doc=doc,
    )
    doc["wall_time_s"] = time.perf_counter() - t0
    doc["output"] = str(out)
    rows = {
        k: doc[k]["predicted"]["relative_stderr"] for k in ("in_hand", "plan", "in_hand_plus_plan")
    }

    def fig(p):
        figure(
            p,
            names=st.names,
            rows=rows,
            cand_table=doc["candidates"]["runs"],
            plan_counts=plan.counts,
        )

    write_folder(out, plan=plan_doc, runs=runs, doc=doc, figure=fig, run_up_s=args.settle_s)
    if args.json:
        emit_json(doc)
    else:
        print("\n".join(_summary(doc, st.names)))
        print(f"\nwrote {out}/plan.yaml, design.json, design.png ({doc['wall_time_s']:.0f} s)")
    return 0


def _checked(fn, *a, **kw):
    try:
        return fn(*a, **kw)
    except RuntimeError as e:
        raise InputError(f"{e} at the design point; check the parameters", where="--fitted")


def _report(S, Q, names, values, fix):
    cov = scatter(S, Q)
    return {
        "predicted": predicted(cov, names, values),
        "predicted_white": predicted(np.linalg.pinv(S), names, values),
        "identifiability": identifiability(np.linalg.pinv(cov), names, fixers=fix),
    }


def _document(args, st: _Run, plan, table):
    spec, names, values, sim = st.spec, st.names, st.values, st.sim
    fix = fixers_from(st.info_c.S, st.cost, [st.cands[i].label for i in sim.kept])
    S_plan = np.einsum("i,ipq->pq", plan.counts, st.info_c.S)
    Q_plan = np.einsum("i,ipq->pq", plan.counts, st.info_c.Q)
    S_hand, Q_hand = st.info_h.S.sum(0), st.info_h.Q.sum(0)
    cov_all = scatter(S_plan + S_hand, Q_plan + Q_hand)
    weak = identifiability(np.linalg.pinv(cov_all), names)["combinations"][0]["vector"]
    v = np.asarray([weak[n] for n in names])
    cand_rows = _candidate_rows(st, plan, v)
    return {
        "format": "pantojax-design/1",
        "config": st.cfg.path,
        "parameters": {
            n: {"key": k, "value": x, "unit": spec.units[k]}
            for n, k, x in zip(names, spec.parameters, values)
        },
        "point": {
            "values": st.point.source["values"],
            "noise_m": st.point.sigma_m,
            "noise_source": st.point.source["noise"],
            "ram_noise_source": st.point.source["ram_noise"],
        },
        "budget_s": args.budget_s,
        "objective": "-log det of the covariance of the fitted parameters (log-parameters)"
        + (", added to the data in hand" if args.augment else ", plan alone"),
        "method_comparison": table,
        "plan": {
            "seconds": plan.seconds,
            "runs": [r for r in cand_rows if r["planned"]],
            **_report(S_plan, Q_plan, names, values, fix),
        },
        "in_hand": {
            "dataset": str(spec.dataset),
            "artefacts": st.artefacts.to_json(),
            "runs": [
                {
                    "id": rid,
                    "information": np.round(m, 9).tolist(),
                    "start_noise_share": np.round(q, 9).tolist(),
                }
                for rid, m, q in zip(st.prep.fit_ids, st.info_h.S, st.info_h.Q)
            ],
            **_report(S_hand, Q_hand, names, values, fix),
        },
        "in_hand_plus_plan": _report(S_hand + S_plan, Q_hand + Q_plan, names, values, fix),
        "candidates": {
            "count": len(st.cands),
            "simulated": len(sim.kept),
            "dropped": [{"label": st.cands[i].label, "why": w} for i, w in sim.dropped.items()],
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
            "start_noise_share": "the scatter that the sensor noise of each window's"
            " measured start positions adds when the fit starts from them without estimating"
            " their offsets (fit.start_offsets: false; else zero)",
            "ram_noise_share": "the scatter that the ram sensor's noise adds through the"
            " fit's smoothed ram (a sine run's periodic smoother; common to the run's windows;"
            " none for a multi-sine or chirp, nor with fit.ram_smoothing local or none)",
            "predicted": "standard errors of the fit as it is: S^-1 (S + Q) S^-1, Q the two"
            " shares above (white sensor noise, start positions, smoothed ram; linearised,"
            " model right)",
            "predicted_white": "white sensor noise only: the fit's own Gauss-Newton formula"
            " (what fitted.json's stderr report)",
        },
    }


def _candidate_rows(st: _Run, plan, v) -> list:
    """One row per simulated candidate: what it is, its information, its share of the
    weakest combination `v` per second."""
    rows = []
    for j, i in enumerate(st.sim.kept):
        c = st.cands[i]
        rows.append(
            {
                "label": c.label,
                "kind": c.kind,
                "frequencies_hz": list(c.frequencies_hz),
                "amplitude_m": c.amplitude_m,
                "duration_s": c.duration_s,
                "planned": int(plan.counts[j]),
                "logdet": float(np.linalg.slogdet(st.info_c.S[j])[1]),
                "weak_info_per_s": float(v @ st.info_c.S[j] @ v / st.cost[j]),
                "peak_m": st.sim.peak_m[i],
                "information": np.round(st.info_c.S[j], 9).tolist(),
                "start_noise_share": np.round(st.info_c.Q[j] - st.info_c.Q_ram[j], 9).tolist(),
                "ram_noise_share": np.round(st.info_c.Q_ram[j], 9).tolist(),
            }
        )
    return rows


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
