"""`python -m fit --config bs129.yaml`: the main job (parse, call `fit._fitting`, write and
print; the results folder, checkpoints and Ctrl-C are handled here)."""

import argparse
import dataclasses
import sys
import time
from pathlib import Path

from pantojax import InputError, check_output_dir, load_config, remove_empty, write_json
from pantojax.cli import emit_json

from ._checkpoint import CHECKPOINT, fingerprint, read_checkpoint, write_checkpoint
from ._fitting import FitInputs, fit_figures, fit_result, solve
from ._report import make_results_dir, plan_results_dir, summary_lines
from ._result import FitResult
from ._run import missed_channel_warning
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
    """A fit checked and ready to run, with where it writes."""

    inputs: FitInputs
    out: _Output
    state: object  # LMState resumed from a checkpoint, or None
    fp: dict  # the problem's fingerprint, for checkpoints


def _setup(args, log) -> _Setup:
    """Everything checked before any work: config, dataset, plausibility, windows, output
    folder, checkpoint."""
    if args.out is not None and not str(args.out).strip():
        raise InputError("is empty: give a folder", where="--out")
    if args.resume and args.out:
        raise InputError(
            "does not apply with --resume: a resumed fit writes into the folder it resumes",
            where="--out",
        )
    cfg = load_config(str(args.config))
    if args.resume:
        outdir = Path(args.resume)
        if outdir.exists() and not outdir.is_dir():
            raise InputError(f"{args.resume} is not a folder", where="--resume")
        check_output_dir(outdir, what="--resume", overwrite=True)
    else:  # the results folder is checked before the dataset is read or searched
        spec = parse_fit_spec(cfg, dataset_override=None if args.data is None else str(args.data))
        planned = plan_results_dir(spec.output, Path(cfg.path).stem, args.out, args.overwrite,
                                   where=cfg.path)
    inputs = FitInputs.load(
        cfg,
        dataset=args.data,
        max_iterations=args.max_iterations,
        warn=lambda m: print(m, file=sys.stderr, flush=True),
    )
    cfg, spec, ds = inputs.config, inputs.spec, inputs.dataset
    fp = fingerprint(cfg, spec, ds)
    state = None
    if args.resume:
        state = read_checkpoint(
            outdir / CHECKPOINT,
            fp,
            n_params=len(spec.parameters),
            n_windows=inputs.prepared.W_fit.n_windows,
        )
        log(f"resuming from {outdir / CHECKPOINT} at iteration {state.iteration}")
        out = _Output(outdir, None)
    else:
        out = _Output(planned, None if args.out else Path(cfg.path).stem)
    return _Setup(inputs, out, state, fp)


def run(args) -> int:
    log = (lambda m: None) if args.quiet else (lambda m: print(m, file=sys.stderr, flush=True))
    t_start = time.perf_counter()
    setup = _setup(args, log)
    try:
        return _fit(args, log, t_start, setup)
    finally:
        setup.out.cleanup()


def _interrupted(args, setup: _Setup, written) -> int:
    if written or setup.state is not None:
        print(
            f"interrupted: checkpoint kept in {setup.out.dir / CHECKPOINT}; continue with"
            f" python -m fit --config {args.config} --resume {setup.out.dir}",
            file=sys.stderr,
        )
    else:
        print(
            "interrupted before the first iteration finished: no checkpoint was written"
            " (nothing to resume)",
            file=sys.stderr,
        )
    return 130


def _fit(args, log, t_start, setup: _Setup) -> int:
    inputs, out, state = setup.inputs, setup.out, setup.state
    ds = inputs.dataset
    kind = "SYNTHETIC" if ds.synthetic else "measured/digitised"
    log(f"dataset {ds.name} ({kind}, {len(ds.runs)} runs) -> results in {out.dir}")
    written = []

    def checkpoint_writer(state_doc):
        if state_doc["iteration"] == 0 and not written and state is None:
            return  # nothing done yet: no checkpoint to resume from
        write_checkpoint(out.path(CHECKPOINT), setup.fp, state_doc)
        written.append(state_doc["iteration"])

    try:  # a Ctrl-C right after the first log line inside is still this handler's
        solved = solve(inputs, state=state, checkpoint=checkpoint_writer, log=log)
    except KeyboardInterrupt:
        return _interrupted(args, setup, written)
    figs = None if args.no_figures else fit_figures(inputs, solved, out.path(""))
    result = fit_result(inputs, solved, figures=figs, wall_time_s=time.perf_counter() - t_start)
    _warn(result)
    doc = result.to_json()
    write_json(out.path("fitted.json"), doc, indent=2)
    outdir = out.dir
    (outdir / CHECKPOINT).unlink(missing_ok=True)
    if args.json:
        emit_json(doc)
    else:
        print("\n".join(summary_lines(doc)))
        print(f"\nwrote {outdir / 'fitted.json'} ({doc['wall_time_s']:.0f} s)")
    if result.covariance_failed:
        print(
            f"error: the fit failed: {result.optimiser['reason']}; what it reached is in"
            f" {outdir / 'fitted.json'} (no standard errors)",
            file=sys.stderr,
        )
        return 1
    return 0


def channel_gaps(result: FitResult) -> dict:
    """Per fitted channel, residual RMS over signal RMS on the fit runs together (each run's
    RMS values from fitted.json's runs, weighted alike)."""
    out = {}
    runs = [r for r in result.runs if r["role"] == "fit"]
    for c in result.windows["channels"]:
        pairs = [(r["channels"][c].get("rms_residual_m"), r["channels"][c].get("rms_signal_m"))
                 for r in runs if c in r["channels"]]
        pairs = [(a, b) for a, b in pairs if a is not None and b is not None]
        signal = sum(b * b for _, b in pairs)
        if signal > 0:
            out[c] = (sum(a * a for a, _ in pairs) / signal) ** 0.5
    return out


def _warn(result: FitResult) -> None:
    for n, p in result.parameters.items():
        if p.stderr is None:
            print(f"warning: {n}: no standard error: {p.stderr_reason}", file=sys.stderr)
    for c, gap in channel_gaps(result).items():
        if gap > 1.0:
            print(missed_channel_warning(c, gap), file=sys.stderr)
    if not result.optimiser["converged"]:
        print(f"warning: the fit did not converge: {result.optimiser['reason']}",
              file=sys.stderr)
