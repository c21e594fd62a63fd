"""`python -m fit diagnose`: the sim-to-real gap report (docs/diagnose.md)."""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

from pantojax import (
    atomic_write,
    check_output_dir,
    load_config,
    made_dirs,
    remove_empty,
    write_json,
)
from pantojax.cli import emit_json

from .._job import add_common_options
from .api import DiagnoseInputs, check_only, diagnose
from .figures import figures
from .report import report_md, summary

HELP = (
    "Sim-to-real gap diagnosis: fit the baseline (or read --fitted), break the residual down"
    " by run, channel, harmonic and phase of the cycle against a noise floor, rank a catalogue"
    " of unmodelled effects by a score test at the fitted model, refit the leading ones and"
    " judge them on held-out runs. Writes report.md, diagnosis.json and figures to --out."
)


def build(p: argparse.ArgumentParser) -> None:
    add_common_options(p, "report folder")
    p.add_argument(
        "--fitted", metavar="FILE", help="read the baseline from a fitted.json instead of fitting"
    )
    p.add_argument(
        "--only",
        metavar="NAMES",
        help="comma-separated candidate names to consider (default: the whole catalogue)",
    )
    p.add_argument("--no-figures", action="store_true", help="skip the figures (faster)")
    p.add_argument("--json", action="store_true", help="print the JSON document only")
    p.add_argument("--quiet", action="store_true", help="no progress lines")


def _check_out(args, spec, cfg_path) -> Path:
    if args.out is not None:
        check_output_dir(args.out, what="--out", overwrite=args.overwrite)
        return Path(args.out)
    check_output_dir(spec.output, what=f"{cfg_path}: fit.output", overwrite=True)
    stem = Path(spec.output) / "diagnose"
    d, i = stem, 2
    while d.exists():
        d = Path(f"{stem}-{i}")
        i += 1
    return d


def run(args) -> int:
    log = (lambda m: None) if args.quiet else (lambda m: print(m, file=sys.stderr, flush=True))
    cfg = load_config(args.config)
    only = check_only(args.only, where="--only") if args.only is not None else None
    inputs = DiagnoseInputs.load(
        cfg,
        dataset=args.data,
        fitted=args.fitted,
        only=only,
        warn=lambda m: print(m, file=sys.stderr, flush=True),
    )
    outdir = _check_out(args, inputs.spec, cfg.path)
    ds = inputs.dataset
    kind = "SYNTHETIC" if ds.synthetic else "measured/digitised"
    log(f"dataset {ds.name} ({kind}, {len(ds.runs)} runs) -> report in {outdir}")
    diag = diagnose(inputs, log=log)
    made = made_dirs(outdir)
    try:
        if not args.no_figures:
            diag = dataclasses.replace(diag, figures=figures(outdir, diag.to_json(), diag.arrays))
        doc = diag.to_json()
        write_json(outdir / "diagnosis.json", doc, indent=2)
        atomic_write(outdir / "report.md", report_md(doc))
    finally:
        remove_empty(made)
    if args.json:
        emit_json(doc)
    else:
        print(summary(doc))
        print(f"\nwrote {outdir / 'report.md'} and diagnosis.json ({doc['wall_time_s']:.0f} s)")
    return 0
