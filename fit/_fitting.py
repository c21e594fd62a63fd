"""`fit.fit`: a config and a dataset in, a `FitResult` (the `fitted.json` document) out.

The steps are public so that a caller can act between them, as `python -m fit` does
(results folder, checkpoints, Ctrl-C): `FitInputs.load` checks everything before any work,
`solve` runs Levenberg-Marquardt and evaluates the fitted model, `fit_figures` draws it,
`fit_result` writes the document. `fit` chains them.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from pantojax import Config, Dataset, InputError, load_config, load_dataset

from . import _artefacts, _offsets
from ._artefacts import Artefacts
from ._checks import check_dataset, window_notes
from ._optimise import FitFailed, LMResult, LMState
from ._report import figures, free_runs
from ._result import FORMAT, FitResult, ParameterEstimate
from ._run import (
    Evaluation,
    Prepared,
    band_gaps,
    build_problem,
    evaluate,
    loss_per_sample,
    parameter_table,
    prepare,
    run_lm,
    short_name,
    start_nuisance,
    total_gap,
)
from ._spec import FitSpec, parse_fit_spec

NOTES = {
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
}
METHOD = (
    "Levenberg-Marquardt, forward-mode Jacobians, nuisance initial rates eliminated by Schur"
    " complement"
)


def _to_stderr(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


@dataclasses.dataclass(frozen=True)
class FitInputs:
    """A fit checked and ready to run: the config, its `fit:` section, the dataset (with the
    recorder's artefacts taken out, `fit.artefacts`) and the windows cut from it."""

    config: Config
    spec: FitSpec
    dataset: Dataset
    prepared: Prepared
    artefacts: Artefacts = Artefacts("none")

    @classmethod
    def load(
        cls,
        config: Config | str | Path,
        *,
        dataset: str | Path | None = None,
        max_iterations: int | None = None,
        warn: Callable[[str], None] = _to_stderr,
    ) -> FitInputs:
        """Read and check a fit before any work (InputError on bad input).

        Arguments:
            config: a `Config`, or a config file (a bare name is looked up in ./, then
                configs/).
            dataset: a dataset folder instead of the config's `fit.dataset`.
            max_iterations: instead of `fit.optimiser.max_iterations` (>= 0).
            warn: where the dataset's plausibility warnings go (default: stderr).
        """
        cfg = config if isinstance(config, Config) else load_config(str(config))
        spec = parse_fit_spec(cfg, dataset_override=None if dataset is None else str(dataset))
        if max_iterations is not None:
            if max_iterations < 0:
                raise InputError(f"must be >= 0, got {max_iterations}", where="--max-iterations")
            spec = dataclasses.replace(spec, max_iterations=max_iterations)
        ds = load_dataset(spec.dataset)
        check_dataset(cfg, spec, ds, warn)
        # the recorder's artefacts (mains pickup, drift, its filter) out of the records
        arte, ds = _artefacts.from_records(spec, ds)
        arte, prep = _artefacts.with_recorder(arte, prepare(spec, ds))
        return cls(cfg, spec, ds, prep, arte)


@dataclasses.dataclass(frozen=True)
class Solved:
    """The optimiser's end and the fitted model evaluated on the fitted and held-out runs."""

    prob: object
    result: LMResult
    ev_fit: Evaluation
    ev_held: Evaluation | None
    # the windows as compared (the sensors' offsets taken out where they were kept)
    prepared: Prepared
    offsets: _offsets.SensorOffsets

    @property
    def u(self):
        return self.result.state.u


def solve(
    inputs: FitInputs,
    *,
    state: LMState | None = None,
    progress: Callable | None = None,
    checkpoint: Callable[[dict], None] | None = None,
    log: Callable[[str], None] | None = None,
) -> Solved:
    """Fit the configured parameters by Levenberg-Marquardt (from `state` when resuming)
    and evaluate the result; `progress(iteration, cost, lambda, params)` after each
    iteration (default: a line to `log`), `checkpoint(state_doc)` whenever a state is worth
    keeping. A start the model cannot simulate is an InputError naming the config."""
    log = log or (lambda m: None)
    spec, ds, prep = inputs.spec, inputs.dataset, inputs.prepared
    for note in window_notes(spec, ds):
        log(note)
    for note in inputs.artefacts.lines_of_text():
        log(note)
    log(
        f"fit runs: {', '.join(prep.fit_ids)}; held out: {', '.join(prep.heldout_ids) or 'none'};"
        f" {prep.W_fit.n_windows} windows of {spec.window_s} s"
    )
    prob, start = build_problem(inputs.config, prep)
    # records that drift carry sensor offsets: each window fitted up to a constant
    prob = dataclasses.replace(prob, free_offsets=inputs.artefacts.free_offsets)
    names = [short_name(k) for k in spec.parameters]

    def iteration_line(it, cost, lam, p):
        vals = "  ".join(f"{n}={v:.5g}" for n, v in zip(names, p))
        log(f"  iter {it:3d}  cost {cost:.6g}  lambda {lam:.2g}  {vals}")

    try:
        log("compiling the window solver (first iteration includes compilation) ...")
        res = run_lm(prob, start, prep.W_fit, spec, state=state,
                     progress=progress or iteration_line, checkpoint=checkpoint)
    except FitFailed as e:
        raise InputError(f"{e}; check the starting values and bounds",
                         where=inputs.config.path) from None
    log(f"optimiser: {res.reason} after {res.n_iterations} iterations ({res.seconds:.1f} s)")
    offsets = _offsets.SensorOffsets(False, reason="not looked for (fit.artefacts: none)")
    V_held = None  # the held-out nuisance, where the offsets' test has refitted it
    if inputs.artefacts.mode != "none":
        offsets, res, prep, V_held = _offsets.resolve(prob, res, prep, spec, start_nuisance,
                                                      log)
        log(offsets.line())
    u = res.state.u
    ev_fit = evaluate(prob, u, prep.W_fit, V=res.state.V, refine=False)
    ev_held = (
        evaluate(prob, u, prep.W_held, V=V_held, refine=V_held is None,
                 offsets=spec.start_offsets)
        if prep.W_held is not None
        else None
    )
    return Solved(prob, res, ev_fit, ev_held, prep, offsets)


def _roles(prep: Prepared) -> dict:
    return {rid: "fit" for rid in prep.fit_ids} | {rid: "heldout" for rid in prep.heldout_ids}


def fit_figures(inputs: FitInputs, solved: Solved, outdir: Path) -> list[str]:
    """The fitted model against the data, run by run, and the spectra (file names under
    `outdir`, like the thesis's Figs 3.8-3.27)."""
    spec, ds, prep = inputs.spec, inputs.dataset, solved.prepared
    rate = spec.rate_hz or float(min(r.sample_rate_hz for r in ds.runs))
    roles = _roles(prep)
    # the free runs in the order of `roles` (fitted, then held out), as the spectra read them
    free = free_runs(solved.prob, solved.u, ds, list(roles), rate)
    return figures(
        outdir,
        ds=ds,
        windows={"fit": prep.W_fit, "heldout": prep.W_held},
        evaluations={"fit": solved.ev_fit, "heldout": solved.ev_held},
        roles=roles,
        free=free,
        rate_hz=rate,
    )


def _runs(inputs: FitInputs, solved: Solved) -> list:
    roles = _roles(solved.prepared)
    runs = []
    for r in inputs.dataset.runs:
        ev = solved.ev_fit if roles[r.id] == "fit" else solved.ev_held
        d = ev.per_run[r.id]
        tr = sum(s["rms_residual_m"] ** 2 for s in d.values())
        ts = sum(s["rms_signal_m"] ** 2 for s in d.values())
        runs.append(
            {
                "id": r.id,
                "frequency_hz": r.frequency_hz,
                "role": roles[r.id],
                "band": inputs.spec.band(r.frequency_hz),
                "rms_residual_m": float(np.sqrt(tr / len(d))),
                "gap": float(np.sqrt(tr / max(ts, 1e-30))),
                "channels": d,
            }
        )
    return runs


def _parameters(inputs: FitInputs, solved: Solved) -> tuple[dict, list]:
    spec = inputs.spec
    names = [short_name(k) for k in spec.parameters]
    units = [spec.units[k] for k in spec.parameters]
    table, corr = parameter_table(solved.prob, solved.result, names, units, list(spec.parameters))
    params = {
        n: ParameterEstimate(**table[n], start=spec.start[k], bounds=tuple(spec.bounds[k]))
        for n, k in zip(names, spec.parameters)
    }
    return params, corr


def _gaps(spec: FitSpec, ds: Dataset, ev: Evaluation | None) -> dict:
    if ev is None:
        return {"all": None, "by_band": {}}
    return {"all": total_gap(ev), "by_band": band_gaps(spec, ds, ev)}


def fit_result(
    inputs: FitInputs, solved: Solved, *, figures: list[str] | None = None,
    wall_time_s: float,
) -> FitResult:
    """The `FitResult` of a solved fit (the schema of `fitted.json` lives here)."""
    from .design._identify import fitted_identifiability

    spec, ds, prep, res = inputs.spec, inputs.dataset, solved.prepared, solved.result
    params, corr = _parameters(inputs, solved)
    names = list(params)
    W_held, ev_held = prep.W_held, solved.ev_held
    return FitResult(
        format=FORMAT,
        config=inputs.config.path,
        dataset={"path": str(spec.dataset), "name": ds.name, "synthetic": ds.synthetic,
                 "provenance": ds.provenance, "operating_height_m": ds.operating_height_m},
        parameters=params,
        correlation={"names": names, "matrix": corr},
        runs=_runs(inputs, solved),
        loss={
            "fit_per_sample": loss_per_sample(solved.prob, solved.u, res.state.V, prep.W_fit),
            "heldout_per_sample": (
                loss_per_sample(solved.prob, solved.u, ev_held.V, W_held)
                if ev_held is not None else None
            ),
        },
        fit_gap=_gaps(spec, ds, solved.ev_fit),
        heldout_gap=_gaps(spec, ds, ev_held),
        optimiser={
            "method": METHOD,
            "iterations": res.n_iterations,
            "converged": res.converged,
            "reason": res.reason,
            "seconds": res.seconds,
            "residual_variance": res.sigma2,
            "dof": res.dof,
            "covariance": res.covariance.to_json(names),
            "history": res.state.history,
        },
        windows={
            "length_s": spec.window_s,
            "per_run": spec.windows_per_run,
            "skip_s": spec.skip_s,
            "channels": list(spec.channels),
            "channel_scale_1_m": prep.scale.tolist(),
        },
        artefacts={**inputs.artefacts.to_json(),
                   "sensor_offsets": solved.offsets.to_json()},
        notes=dict(NOTES),
        identifiability=fitted_identifiability(solved.prob, solved.u, res.cov_u, names),
        figures=figures,
        wall_time_s=wall_time_s,
    )


def fit(
    config: Config | str | Path | FitInputs,
    *,
    dataset: str | Path | None = None,
    max_iterations: int | None = None,
    figures_dir: str | Path | None = None,
    log: Callable[[str], None] | None = None,
) -> FitResult:
    """Fit the configured parameters (the config's `fit:` section) to a trace dataset.

    Arguments:
        config: a `Config`, a config file, or `FitInputs` already loaded.
        dataset: a dataset folder instead of the config's `fit.dataset`.
        max_iterations: instead of `fit.optimiser.max_iterations`.
        figures_dir: an existing folder to draw the figures into (default: none drawn).
        log: progress sink, one line per call (default: silent).

    Returns:
        the `FitResult`; `result.to_json()` is the `fitted.json` document.
    """
    t0 = time.perf_counter()
    if isinstance(config, FitInputs):
        if dataset is not None or max_iterations is not None:
            raise ValueError("dataset and max_iterations belong to FitInputs.load when config"
                             " is FitInputs")
        inputs = config
    else:
        inputs = FitInputs.load(config, dataset=dataset, max_iterations=max_iterations)
    solved = solve(inputs, log=log)
    figs = fit_figures(inputs, solved, Path(figures_dir)) if figures_dir is not None else None
    return fit_result(inputs, solved, figures=figs, wall_time_s=time.perf_counter() - t0)
