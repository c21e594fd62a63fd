"""`python -m fit diagnose`: the sim-to-real gap report (docs/diagnose.md)."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from pantojax import (
    InputError,
    atomic_write,
    check_output_dir,
    load_config,
    load_dataset,
    made_dirs,
    remove_empty,
)

from .._checks import check_dataset
from .._job import add_common_options
from .._spec import parse_fit_spec
from .baseline import fitted_values
from .diagnosis import diagnose
from .effects import NAMES
from .figures import figures
from .options import parse_options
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


def clean(x):
    """JSON-safe copy: numpy scalars to Python, non-finite floats to None."""
    if isinstance(x, dict):
        return {str(k): clean(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [clean(v) for v in x]
    if isinstance(x, np.ndarray):
        return clean(x.tolist())
    if isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def run(args) -> int:
    log = (lambda m: None) if args.quiet else (lambda m: print(m, file=sys.stderr, flush=True))
    cfg = load_config(args.config)
    opts = parse_options(cfg)
    spec = parse_fit_spec(cfg, dataset_override=args.data)
    if args.fitted is not None and not Path(args.fitted).is_file():
        raise InputError("no such file (expected a fitted.json)", where=args.fitted)
    if args.fitted is not None:
        fitted_values(args.fitted, spec)  # checked before any work
    outdir = _check_out(args, spec, cfg.path)
    only = None
    if args.only:
        names = [n.strip() for n in args.only.split(",") if n.strip()]
        bad = [n for n in names if n not in NAMES]
        if bad or not names:
            raise InputError(
                f"unknown candidate {bad[0] if bad else args.only!r} (expected names from:"
                f" {', '.join(NAMES)})",
                where="--only",
            )
        only = names
    ds = load_dataset(spec.dataset)
    check_dataset(cfg, spec, ds, lambda m: print(m, file=sys.stderr, flush=True))
    kind = "SYNTHETIC" if ds.synthetic else "measured/digitised"
    log(f"dataset {ds.name} ({kind}, {len(ds.runs)} runs) -> report in {outdir}")
    doc = diagnose(cfg, spec, ds, fitted=args.fitted, log=log, opts=opts, only=only)
    arrays = doc.pop("_arrays")
    made = made_dirs(outdir)
    try:
        if not args.no_figures:
            doc["figures"] = figures(outdir, doc, arrays)
        doc = clean(doc)
        atomic_write(outdir / "diagnosis.json", json.dumps(doc, indent=2, allow_nan=False) + "\n")
        atomic_write(outdir / "report.md", report_md(doc))
    finally:
        remove_empty(made)
    if args.json:
        json.dump(doc, sys.stdout, indent=2, allow_nan=False)
        sys.stdout.write("\n")
    else:
        print(summary(doc))
        print(f"\nwrote {outdir / 'report.md'} and diagnosis.json ({doc['wall_time_s']:.0f} s)")
    return 0
