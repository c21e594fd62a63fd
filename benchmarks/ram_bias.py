"""Errors-in-variables bias of the baseline fit from the ram sensor's noise.

    python -m benchmarks.ram_bias [--ram-noise 5e-6 1e-5] [--seeds 77 101 ... 107]
                                  [--variants before after] [--jobs 2] [--json FILE]

Null datasets (no withheld effect) of the benchmark's null-case maker
(`benchmarks/nullcase.py`), with the ram
sensor's noise set to each `--ram-noise` (head 15 um, frame 20 um as there), are fitted with
the benchmark's fit configuration (4 runs, 2 windows of 0.5 s each) once per variant:
`before` (`fit.ram_smoothing: none`, `fit.start_offsets: false`: the fit as it was) and
`after` (the defaults: the ram smoothed, start-position offsets fitted); `smooth-only` and
`offsets-only` change one of the two. Prints, per parameter, ram noise and mode, the fitted value's
offset from the truth (the config the data were made from) in standard errors of the fit:
mean over seeds, and the largest. Results are in benchmarks/README_diagnose.md.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import json
import multiprocessing as mp
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

import pantojax as pj

VARIANTS = {
    "before": ("none", False),
    "after": ("auto", True),
    "smooth-only": ("auto", False),
    "offsets-only": ("none", True),
}


def run_one(job) -> dict:
    from benchmarks import nullcase as nc
    from fit._run import build_problem, parameter_table, prepare, run_lm, short_name
    from fit._spec import parse_fit_spec

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        nc.make_null(tmp / "data", job["seed"], {"ram_m": job["ram_noise"]})
        p = nc.config_for(tmp / "data", tmp)
        doc = yaml.safe_load(p.read_text())
        doc["fit"]["ram_smoothing"], doc["fit"]["start_offsets"] = VARIANTS[job["variant"]]
        p.write_text(yaml.safe_dump(doc, sort_keys=False))
        cfg = pj.load_config(p)
        spec = parse_fit_spec(cfg)
        prep = prepare(spec, pj.load_dataset(spec.dataset))
        prob, start = build_problem(cfg, prep)
        t0 = time.perf_counter()
        res = run_lm(prob, start, prep.W_fit, spec)
        keys = list(spec.parameters)
        names = [short_name(k) for k in keys]
        table, _ = parameter_table(prob, res, names, [spec.units[k] for k in keys], keys)
    truth = {short_name(k): float(pj.model_leaf(cfg.model, k)) for k in keys}
    return dict(
        job,
        seconds=time.perf_counter() - t0,
        params={
            n: dict(
                value=e["value"],
                stderr=e["stderr"],
                truth=truth[n],
                z=(e["value"] - truth[n]) / e["stderr"],
            )
            for n, e in table.items()
        },
        ram=[f.summary() for f in prep.W_fit.ram_fits],
    )


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.ram_bias",
                                description=__doc__.splitlines()[0])
    p.add_argument("--ram-noise", type=float, nargs="+", default=[5e-6, 1e-5], metavar="M")
    p.add_argument("--seeds", type=int, nargs="+", default=[77, *range(101, 108)])
    p.add_argument("--variants", nargs="+", default=["before", "after"], choices=list(VARIANTS))
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--json", metavar="FILE", help="write every fit's result to FILE (new file)")
    args = p.parse_args(argv)
    if args.json and Path(args.json).exists():
        p.error(f"--json {args.json}: file exists; not overwriting it")
    jobs = [dict(ram_noise=a, seed=s, variant=m)
            for a in args.ram_noise for m in args.variants for s in args.seeds]
    out = []
    with cf.ProcessPoolExecutor(args.jobs, mp_context=mp.get_context("spawn")) as ex:
        for r in ex.map(run_one, jobs):
            out.append(r)
            zs = " ".join(f"{n} {e['z']:+.2f}" for n, e in r["params"].items())
            print(f"ram {r['ram_noise']:.0e} {r['variant']:<12} seed {r['seed']}: {zs}",
                  flush=True)
    print("\nbias = mean over seeds of z = (fit - truth) / stderr; its own sd is"
          f" 1/sqrt({len(args.seeds)}) = {1 / np.sqrt(len(args.seeds)):.2f} if the stderr is right")
    print("parameter  ram noise  variant       bias   sd(z)  max |z|")
    for a in args.ram_noise:
        for m in args.variants:
            rs = [r for r in out if r["ram_noise"] == a and r["variant"] == m]
            for n in rs[0]["params"]:
                z = np.array([r["params"][n]["z"] for r in rs])
                print(f"{n:<10} {a * 1e6:6.0f} um  {m:<12} {z.mean():+6.2f} {z.std(ddof=1):6.2f}"
                      f" {np.abs(z).max():8.2f}")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1, default=float) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
