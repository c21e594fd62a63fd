"""`python -m fit --config bs129.yaml`: the main job."""

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

from pantojax import InputError, check_output_dir, load_config, load_dataset, remove_empty

from ._checkpoint import CHECKPOINT, fingerprint, read_checkpoint, write_checkpoint
from ._checks import check_dataset, window_notes
from ._optimise import FitFailed
from ._report import (
    figures,
    free_runs,
    make_results_dir,
    plan_results_dir,
    summary_lines,
    write_json,
)
from ._run import (
    band_gaps,
    build_problem,
    evaluate,
    loss_per_sample,
    parameter_table,
    prepare,
    run_lm,
    short_name,
    total_gap,
)
from ._spec import parse_fit_spec


def add_common_options(p: argparse.ArgumentParser, out_what: str = "results folder") -> None:
    """--config, --data, --out and --overwrite, as every fit command takes them."""
    p.add_argument(
        "--config",
        default="bs129.yaml",
        help="config file; a bare name is looked up in ./ then configs/ (default: %(default)s)",
    )
    p.add_argument("--data", metavar="DIR", help="dataset folder (overrides fit.dataset)")
    p.add_argument("--out", metavar="DIR", help=f"{out_what} (default: a new one under fit.output)")
    p.add_argument("--overwrite", action="store_true", help="allow writing into an existing --out")


def build_parser(p: argparse.ArgumentParser) -> None:
    add_common_options(p)
    p.add_argument(
        "--resume", metavar="DIR", help="continue an interrupted fit from DIR/checkpoint.json"
    )
    p.add_argument("--max-iterations", type=int, help="override fit.optimiser.max_iterations")
    p.add_argument("--no-figures", action="store_true", help="skip the figures (faster)")
    p.add_argument("--json", action="store_true", help="print fitted.json on stdout, nothing else")
    p.add_argument("--quiet", action="store_true", help="no progress lines")


def _log(args, msg):
    if not args.quiet:
        print(msg, file=sys.stderr, flush=True)


class _Output:
    """The results folder, made only when the first file is written (a checkpoint or the
    results), and removed again at the end if the run failed before writing anything."""

    def __init__(self, planned: Path, stem: str | None):
        self.dir, self.stem, self.made = planned, stem, None

    def path(self, name: str) -> Path:
        if self.made is None:
            self.dir, self.made = make_results_dir(self.dir, self.stem)
        return self.dir / name

    def cleanup(self) -> None:
        remove_empty(self.made or [])


@dataclasses.dataclass(frozen=True)
class _Setup:
    """A fit checked and ready to run."""

    cfg: object
    spec: object
    ds: object
    prep: object
    out: _Output
    state: object  # LMState resumed from a checkpoint, or None
    fp: dict  # the problem's fingerprint, for checkpoints


def _setup(args, log) -> _Setup:
    """Everything checked before any work: config, dataset, plausibility, windows, output
    folder, checkpoint."""
    cfg = load_config(args.config)
    spec = parse_fit_spec(cfg, dataset_override=args.data)
    if args.max_iterations is not None:
        if args.max_iterations < 0:
            raise InputError(f"must be >= 0, got {args.max_iterations}", where="--max-iterations")
        spec = dataclasses.replace(spec, max_iterations=args.max_iterations)
    ds = load_dataset(spec.dataset)
    check_dataset(cfg, spec, ds, lambda m: print(m, file=sys.stderr, flush=True))
    prep = prepare(spec, ds)
    fp = fingerprint(cfg, spec, ds)
    state = None
    if args.resume:
        outdir = Path(args.resume)
        if outdir.exists() and not outdir.is_dir():
            raise InputError(f"{args.resume} is not a folder", where="--resume")
        state = read_checkpoint(
            outdir / CHECKPOINT, fp, n_params=len(spec.parameters), n_windows=prep.W_fit.n_windows
        )
        check_output_dir(outdir, what="--resume", overwrite=True)
        log(f"resuming from {outdir / CHECKPOINT} at iteration {state.iteration}")
        out = _Output(outdir, None)
    else:
        stem = Path(cfg.path).stem
        planned = plan_results_dir(spec.output, stem, args.out, args.overwrite, where=cfg.path)
        out = _Output(planned, None if args.out else stem)
    return _Setup(cfg, spec, ds, prep, out, state, fp)


def run(args) -> int:
    log = (lambda m: None) if args.quiet else (lambda m: print(m, file=sys.stderr, flush=True))
    t_start = time.perf_counter()
    setup = _setup(args, log)
    try:
        return _fit(args, log, t_start, setup)
    finally:
        setup.out.cleanup()


def _fit(args, log, t_start, setup: _Setup) -> int:
    cfg, spec, ds, prep, out, state = (
        setup.cfg,
        setup.spec,
        setup.ds,
        setup.prep,
        setup.out,
        setup.state,
    )
    kind = "SYNTHETIC" if ds.synthetic else "measured/digitised"
    log(f"dataset {ds.name} ({kind}, {len(ds.runs)} runs) -> results in {out.dir}")
    for note in window_notes(spec, ds):
        log(note)
    log(
        f"fit runs: {', '.join(prep.fit_ids)}; held out: {', '.join(prep.heldout_ids) or 'none'};"
        f" {prep.W_fit.n_windows} windows of {spec.window_s} s"
    )
    prob, start = build_problem(cfg, prep)
    names = [short_name(k) for k in spec.parameters]

    def progress(it, cost, lam, p):
        vals = "  ".join(f"{n}={v:.5g}" for n, v in zip(names, p))
        log(f"  iter {it:3d}  cost {cost:.6g}  lambda {lam:.2g}  {vals}")

    written = []

    def checkpoint_writer(state_doc):
        if state_doc["iteration"] == 0 and not written and state is None:
            return  # nothing done yet: no checkpoint to resume from
        write_checkpoint(out.path(CHECKPOINT), setup.fp, state_doc)
        written.append(state_doc["iteration"])

    try:  # the log line inside: a Ctrl-C right after it is still this handler's
        log("compiling the window solver (first iteration includes compilation) ...")
        res = run_lm(
            prob,
            start,
            prep.W_fit,
            spec,
            state=state,
            progress=progress,
            checkpoint=checkpoint_writer,
        )
    except KeyboardInterrupt:
        if written or state is not None:
            print(
                f"interrupted: checkpoint kept in {out.dir / CHECKPOINT}; continue with"
                f" python -m fit --config {args.config} --resume {out.dir}",
                file=sys.stderr,
            )
        else:
            print(
                "interrupted before the first iteration finished: no checkpoint was written"
                " (nothing to resume)",
                file=sys.stderr,
            )
        return 130
    except FitFailed as e:
        raise InputError(f"{e}; check the starting values and bounds", where=cfg.path) from None
    log(f"optimiser: {res.reason} after {res.n_iterations} iterations ({res.seconds:.1f} s)")
    units = [spec.units[k] for k in spec.parameters]
    params, corr = parameter_table(prob, res, names, units, list(spec.parameters))
    for n, k in zip(names, spec.parameters):
        params[n]["start"] = spec.start[k]
        params[n]["bounds"] = list(spec.bounds[k])
        if params[n]["stderr"] is None:
            print(f"warning: {n}: no standard error: {params[n]['stderr_reason']}", file=sys.stderr)
    if not res.converged:
        print(f"warning: the fit did not converge: {res.reason}", file=sys.stderr)
    u = res.state.u
    ev_fit = evaluate(prob, u, prep.W_fit, V=res.state.V, refine=False)
    ev_held = (
        evaluate(prob, u, prep.W_held, offsets=spec.start_offsets)
        if prep.W_held is not None
        else None
    )
    roles = {rid: "fit" for rid in prep.fit_ids} | {rid: "heldout" for rid in prep.heldout_ids}
    runs = []
    for r in ds.runs:
        ev = ev_fit if roles[r.id] == "fit" else ev_held
        d = ev.per_run[r.id]
        tr = sum(s["rms_residual_m"] ** 2 for s in d.values())
        ts = sum(s["rms_signal_m"] ** 2 for s in d.values())
        runs.append(
            {
                "id": r.id,
                "frequency_hz": r.frequency_hz,
                "role": roles[r.id],
                "band": spec.band(r.frequency_hz),
                "rms_residual_m": float(np.sqrt(tr / len(d))),
                "gap": float(np.sqrt(tr / max(ts, 1e-30))),
                "channels": d,
            }
        )
    doc = {
        "format": "pantojax-fit/1",
        "config": cfg.path,
        "dataset": {
            "path": str(spec.dataset),
            "name": ds.name,
            "synthetic": ds.synthetic,
            "provenance": ds.provenance,
        },
        "parameters": params,
        "correlation": {"names": names, "matrix": corr},
        "runs": runs,
        "loss": {
            "fit_per_sample": loss_per_sample(prob, u, res.state.V, prep.W_fit),
            "heldout_per_sample": (
                loss_per_sample(prob, u, ev_held.V, prep.W_held) if ev_held is not None else None
            ),
        },
        "fit_gap": {"all": total_gap(ev_fit), "by_band": band_gaps(spec, ds, ev_fit)},
        "heldout_gap": (
            {"all": total_gap(ev_held), "by_band": band_gaps(spec, ds, ev_held)}
            if ev_held is not None
            else {"all": None, "by_band": {}}
        ),
        "optimiser": {
            "method": "Levenberg-Marquardt, forward-mode Jacobians, nuisance initial rates"
            " eliminated by Schur complement",
            "iterations": res.n_iterations,
            "converged": res.converged,
            "reason": res.reason,
            "seconds": res.seconds,
            "residual_variance": res.sigma2,
            "dof": res.dof,
            "covariance": res.covariance.to_json(names),
            "history": res.state.history,
        },
        "windows": {
            "length_s": spec.window_s,
            "per_run": spec.windows_per_run,
            "skip_s": spec.skip_s,
            "channels": list(spec.channels),
            "channel_scale_1_m": prep.scale.tolist(),
        },
        "notes": {
            "gap": "relative: residual RMS over signal RMS (signal mean removed), per window set",
            "stderr": "Gauss-Newton covariance scaled by the residual variance, nuisance rates"
            " marginalised; delta method from bounded log space",
            "stderr_robust": "sandwich covariance clustered by window: also holds when the"
            " residuals are model error rather than white noise; neither covers the bias of a"
            " model that lacks physics the data carry (see python -m fit diagnose)",
            "weakly_identified": "relative stderr (the larger of the two) > 5 % or"
            " |correlation| > 0.98 with another, or no stderr at all",
            "at_bound": "'lower' or 'upper' when the value ended within 0.1 % of the log range"
            " from that bound; its stderr is then null (stderr_reason says why)",
            "covariance": "pseudo-inverse of the normal matrix: eigenvalues below 1e-12 of the"
            " largest count as zero; parameters in that null space get stderr null",
        },
    }
    from .design._identify import fitted_identifiability

    doc["identifiability"] = fitted_identifiability(prob, u, res.cov_u, names)
    if not args.no_figures:
        rate = spec.rate_hz or float(min(r.sample_rate_hz for r in ds.runs))
        free = free_runs(prob, u, ds, [r.id for r in ds.runs], rate)
        doc["figures"] = figures(
            out.path(""),
            ds,
            {"fit": prep.W_fit, "heldout": prep.W_held},
            {"fit": ev_fit, "heldout": ev_held},
            roles,
            free,
            rate,
        )
    doc["wall_time_s"] = time.perf_counter() - t_start
    write_json(out.path("fitted.json"), doc)
    outdir = out.dir
    (outdir / CHECKPOINT).unlink(missing_ok=True)
    if args.json:
        json.dump(doc, sys.stdout, indent=2, allow_nan=False)
        sys.stdout.write("\n")
    else:
        print("\n".join(summary_lines(doc)))
        print(f"\nwrote {outdir / 'fitted.json'} ({doc['wall_time_s']:.0f} s)")
    if not res.covariance.ok:
        print(
            f"error: the fit failed: {res.reason}; what it reached is in"
            f" {outdir / 'fitted.json'} (no standard errors)",
            file=sys.stderr,
        )
        return 1
    return 0
