"""Withheld-effect benchmark of `python -m fit diagnose`, on data nobody here simulated.

    python -m benchmarks.diagnose [--quick] [--nulls N] [--jobs N | --cluster SPEC]
                                  [--seed-offset N] [--json FILE] [--keep DIR]

Every case's dataset is written by `benchmarks/rigsim`, a rig simulator that shares no code
with pantojax or the catalogue of `fit/diagnose/effects.py` (another coordinate, integrator and
formulation of each effect; see its docstring): 7 runs of 4.5 s at 250 samples/s (3 to 18
Hz, 1.5 mm, a distorted ram off each nominal frequency), white sensor noise (ram 10 um or as
the case says, head 15 um, frame 20 um). Each case is diagnosed by the command's own entry
(`python -m fit diagnose --config <case>/diagnose.yaml`, run in-process, guarded: a crash is
counted, not fatal), and its `diagnosis.json` read (`verdict`, `chosen`, `effects` when the
diagnosis gives that list, `ranking`, the baseline's parameters). The cases run in `--jobs`
worker processes here, or with `--cluster local[:N]|tcp://HOST:PORT` as tasks on a Dask
cluster (the `cluster` extra; docs/cluster.md): each task gets its dataset's files, writes
them into a folder of its own and diagnoses it as above, so the workers need this checkout
importable, not the datasets' folder.

Groups (benchmarks/rigsim/_cases.py): `single` catalogued effects at several magnitudes;
`flex` a control bar flexing in the load path; `stop` true stops 10-30 x stiffer than the
config's K_hstf and narrower than w; `pair` two catalogued effects at once; `lag_both` one
lag on both response sensors; `null` nothing withheld, ram noise 5 or 10 um; `artefact`
nothing physical withheld, recorded through anti-alias filters, A/D quantisation, mains
pickup and drift; `height` cases at 1.3 and 2.6 m; `outside` effects outside the catalogue.

Detectability D: RMS over the test runs of the noise-free change the effect makes to the
response channels, over the sensor noise (for pairs also each effect's alone). Metrics and
targets (issue 11): see `summarise`; the results are in benchmarks/README_diagnose.md.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import contextlib
import importlib
import io
import json
import multiprocessing as mp
import os
import sys
import tempfile
import time
import traceback
from pathlib import Path

import numpy as np

from benchmarks.rigsim import _frame, _lanes, cases, expected, write_cases

DETECTABLE = 3.0
BATCH = 24  # cases simulated together (one vectorised integration)
# config key of each fitted parameter -> the rig's truth (benchmarks/rigsim/_lanes.py)
TRUTH_KEYS = {"K_h": "Kh", "B_h": "Bh", "BRKWY": "brkwy", "K_f": "Kf", "m_red": "m_red"}


def named(doc) -> list[str]:
    """The effects the diagnosis names, in order: its `effects` list when it has one, else
    `chosen`."""
    if doc.get("effects") is not None:
        return [e["effect"] for e in doc["effects"]]
    return list(doc.get("chosen") or [])


def run_case(case, folder) -> dict:
    """Diagnose one written case with `python -m fit diagnose`; never raises."""
    from fit.__main__ import main as fit_main
    from pantojax.cli import command_runtime

    command_runtime()  # the worker is a command's process: the persistent compilation cache
    t0 = time.perf_counter()
    out = _record(case)
    err = io.StringIO()
    with tempfile.TemporaryDirectory() as tmp:
        argv = ["diagnose", "--config", str(Path(folder) / "diagnose.yaml"),
                "--out", str(Path(tmp) / "d"), "--no-figures", "--quiet"]  # fmt: skip
        try:
            with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(err):
                rc = fit_main(argv)
        except Exception:  # noqa: BLE001 - a crash is a result here
            out.update(status="traceback", error=traceback.format_exc(limit=6))
            rc = None
        if rc is not None and rc != 0:
            # a defect ends in one 'error: internal error' line (status 1): a crash all the same
            crashed = "error: internal error" in err.getvalue()
            out.update(status="traceback" if crashed else "error",
                       error=err.getvalue().strip()[-500:])  # fmt: skip
        elif rc == 0:
            doc = json.loads((Path(tmp) / "d" / "diagnosis.json").read_text())
            out.update(status="ok", **_digest(doc))
            with contextlib.suppress(Exception):  # the verdict in the diagnosis's own words
                from fit.diagnose.report import verdict_text

                out["why"] = verdict_text(doc)
    out["seconds"] = time.perf_counter() - t0
    return out


def _record(case) -> dict:
    return dict(name=case["name"], group=case["group"], effects=case["effects"],
                expected=expected(case), seed=case["seed"], height=case.get("height", 2.0),
                ram_noise_m=case.get("ram_noise_m", 1e-5))  # fmt: skip


def pack(folder) -> dict[str, bytes]:
    """A written case's files (relative path -> bytes), for a worker on another machine."""
    folder = Path(folder)
    return {p.relative_to(folder).as_posix(): p.read_bytes()
            for p in sorted(folder.rglob("*")) if p.is_file()}  # fmt: skip


def unpack(files: dict[str, bytes], folder) -> Path:
    """Write packed files into `folder`, its diagnose.yaml pointed at the dataset there."""
    import yaml

    folder = Path(folder)
    for rel, data in files.items():
        (folder / rel).parent.mkdir(parents=True, exist_ok=True)
        (folder / rel).write_bytes(data)
    cfg = folder / "diagnose.yaml"
    doc = yaml.safe_load(cfg.read_text())
    doc["fit"]["dataset"] = str(folder.resolve())
    cfg.write_text(yaml.safe_dump(doc, sort_keys=False))
    return folder


def run_packed(case, files) -> dict:
    """`run_case` on a cluster worker: the case's files unpacked into a folder of its own."""
    with tempfile.TemporaryDirectory() as tmp:
        return run_case(case, unpack(files, Path(tmp) / case["name"]))


def _digest(doc) -> dict:
    ranking = doc.get("ranking") or []
    effects = doc.get("effects")
    return dict(
        verdict=doc["verdict"],
        named=named(doc),
        chosen=doc.get("chosen") or [],
        aliases={e["effect"]: [a["effect"] for a in e.get("aliases") or []]
                 for e in effects or []},
        effects_list=None if effects is None else [
            {k: e.get(k) for k in ("effect", "share_of_excess", "heldout_gap_after")}
            for e in effects
        ],
        top1=ranking[0]["effect"] if ranking else None,
        best_fraction=max((e.get("explained_fraction") or 0.0 for e in ranking
                           if e.get("refitted")), default=None),
        heldout_gap_before=doc.get("heldout_gap_before"),
        heldout_gap_after=doc.get("heldout_gap_after"),
        baseline=(doc.get("baseline") or {}).get("parameters"),
        baseline_stderr=(doc.get("baseline") or {}).get("stderr"),
    )  # fmt: skip


# --------------------------------------------------------------------------------------------
# Metrics


def _found(r, names) -> bool:
    """Whether the diagnosis named one of `names` ("a+b": both a and b), counting an effect
    listed as an alias of a named one (the held-out data could not tell them apart)."""
    got = set(r.get("named", []))
    for alts in (r.get("aliases") or {}).values():
        got.update(alts)
    return any(all(p in got for p in n.split("+")) for n in names)


def _first_ok(r) -> bool:
    """Whether the first named effect is the planted one, or has it as an alias."""
    if not r["named"]:
        return False
    first = [r["named"][0], *(r.get("aliases") or {}).get(r["named"][0], [])]
    return any(n in r["expected"][0] for n in first)


def _spurious(r) -> bool:
    """Whether a single-effect case named an effect that is neither the planted one nor
    has it among its aliases (a stand-in the held-out runs cannot tell from the planted
    effect is the planted effect found, as `_first_ok` counts it)."""
    al = r.get("aliases") or {}
    planted = r["expected"][0]
    return any(n not in planted and not any(a in planted for a in al.get(n, []))
               for n in r["named"])


def _pct(k, n):
    return f"{k}/{n} ({100 * k / n:.0f} %)" if n else "0/0"


def summarise(results, truth) -> str:
    ok = [r for r in results if r["status"] == "ok"]
    L = [f"cases {len(results)}: diagnosed {len(ok)}, tracebacks"
         f" {sum(r['status'] == 'traceback' for r in results)}, error exits"
         f" {sum(r['status'] == 'error' for r in results)}"]  # fmt: skip
    one = [r for r in ok if len(r["expected"]) == 1 and r["group"] != "lag_both"]
    det = [r for r in one if r["detectability"] >= DETECTABLE]
    top1 = sum(_first_ok(r) for r in det)
    rank1 = sum(r["top1"] in r["expected"][0] for r in det)
    L.append(f"single effects, D >= {DETECTABLE:g}: named first {_pct(top1, len(det))}"
             f" [target >= 95 %]; top of the ranking {_pct(rank1, len(det))}")  # fmt: skip
    for grp in ("single", "flex", "stop", "height", "recorded"):
        g = [r for r in det if r["group"] == grp]
        if g:
            k = sum(_first_ok(r) for r in g)
            L.append(f"  {grp}: {_pct(k, len(g))}")
    spur = [r for r in one if _spurious(r)]
    L.append(f"single-effect cases with a spurious extra effect named: {_pct(len(spur), len(one))}"
             " [target <= 5 %]")  # fmt: skip
    pairs = [r for r in ok if r["group"] in ("pair", "lag_both")]
    pdet = [
        r
        for r in pairs
        if r["group"] == "lag_both"
        and r["detectability"] >= DETECTABLE
        or r["group"] == "pair"
        and min(r["detectability_each"].values()) >= DETECTABLE
    ]
    both = [r for r in pdet if all(_found(r, e) for e in r["expected"])]
    L.append(f"pairs (and one lag on both sensors), D >= {DETECTABLE:g} each: both found"
             f" {_pct(len(both), len(pdet))} [target >= 90 %]")  # fmt: skip
    quiet = [r for r in ok if r["group"] in ("null", "artefact")
             or (r["group"] == "height" and not r["effects"])]  # fmt: skip
    phys = [r for r in quiet if r["named"]]
    fa = [r for r in quiet if r["verdict"] != "no_significant_gap"]
    L.append(
        f"null and artefact-only: {len(quiet)} datasets, physical attributions {len(phys)}"
        f" [target 0], false alarms {_pct(len(fa), len(quiet))} [target <= 1 %]"
    )
    for grp in ("null", "artefact"):
        g = [r for r in quiet if r["group"] == grp]
        if g:
            L.append(f"  {grp}: false alarms {_pct(sum(r in fa for r in g), len(g))}")
    outs = [r for r in ok if r["group"] == "outside"]
    L.append(f"outside the catalogue: unexplained "
             f"{_pct(sum(r['verdict'] == 'unexplained' for r in outs), len(outs))}"
             " [target >= 90 %]")  # fmt: skip
    L += bias_lines([r for r in ok if r["group"] == "null"], truth)
    return "\n".join(L)


def bias_lines(nulls, truth) -> list[str]:
    """Baseline bias on the null cases, in standard errors of the estimate (the spread of the
    estimates over the null draws of the same ram noise)."""
    L = ["baseline bias on null datasets, mean(fitted - truth) / sd over draws [target < 1]:"]
    for noise in sorted({r["ram_noise_m"] for r in nulls}):
        g = [r for r in nulls if r["ram_noise_m"] == noise and r.get("baseline")]
        if len(g) < 2:
            continue
        parts = []
        for k, tk in TRUTH_KEYS.items():
            v = np.array([r["baseline"][k] for r in g if k in r["baseline"]])
            if v.size < 2:
                continue
            sd = float(np.std(v, ddof=1))
            parts.append(f"{k} {(np.mean(v) - truth[tk]) / sd:+.2f}"
                         f" ({100 * (np.mean(v) / truth[tk] - 1):+.2f} %)")  # fmt: skip
        L.append(f"  ram noise {noise * 1e6:g} um, {len(g)} draws: " + ", ".join(parts))
    return L


def _named_text(r) -> str:
    """The named effects, each followed by its aliases as "(~a, ~b)"."""
    al = r.get("aliases") or {}
    return ", ".join(n + (" (" + ", ".join("~" + a for a in al[n]) + ")" if al.get(n) else "")
                     for n in r["named"]) or "-"


def table(results) -> str:
    L = ["| case | group | D | verdict | named | top of ranking | best refit | gap before"
         " -> after |",
         "| --- | --- | --- | --- | --- | --- | --- | --- |"]  # fmt: skip
    for r in results:
        if r["status"] != "ok":
            last = r["error"].splitlines()[-1][:80] if r["error"] else ""
            L.append(f"| {r['name']} | {r['group']} | {r.get('detectability', 0):.1f} |"
                     f" **{r['status']}** | {last} | | | |")  # fmt: skip
            continue
        D = f"{r['detectability']:.1f}"
        if r.get("detectability_each"):
            D += " (" + ", ".join(f"{v:.1f}" for v in r["detectability_each"].values()) + ")"
        bf = "-" if r["best_fraction"] is None else f"{r['best_fraction']:.2f}"
        gb, ga = r["heldout_gap_before"], r["heldout_gap_after"]
        gap = "-" if gb is None else f"{gb:.4f} -> {ga:.4f}"
        L.append(f"| {r['name']} | {r['group']} | {D} | {r['verdict']} |"
                 f" {_named_text(r)} | {r['top1']} | {bf} | {gap} |")  # fmt: skip
    return "\n".join(L)


# --------------------------------------------------------------------------------------------
# Command


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.diagnose",
                                description=__doc__.splitlines()[0])  # fmt: skip
    p.add_argument("--quick", action="store_true", help="one or two cases of each group")
    p.add_argument(
        "--nulls",
        type=int,
        default=None,
        metavar="N",
        help="null datasets (half ram noise 5 um, half 10 um; default 6, quick 2)",
    )
    p.add_argument("--only", metavar="GROUPS", help="comma-separated groups to run")
    p.add_argument(
        "--jobs",
        type=int,
        default=min(2, os.cpu_count() or 1),
        help="worker processes (default: %(default)s)",
    )
    from pantojax.cli import cluster_option

    cluster_option(p, "the cases instead of --jobs")
    p.add_argument("--json", metavar="FILE", help="write every case's result to FILE (new file)")
    p.add_argument("--keep", metavar="DIR", help="keep the datasets in DIR (new folder)")
    p.add_argument(
        "--seed-offset",
        type=int,
        default=0,
        metavar="N",
        help="shift every seed by N: a fresh draw of noise, rams and offsets",
    )
    args = p.parse_args(argv)
    for opt, path in (("--json", args.json), ("--keep", args.keep)):
        if path and Path(path).exists():
            print(f"error: {opt} {path}: exists; not overwriting it", file=sys.stderr)
            return 2
    if args.nulls is not None and args.nulls < 0:
        print(f"error: --nulls {args.nulls}: expected a count >= 0", file=sys.stderr)
        return 2
    todo = cases(quick=args.quick, nulls=args.nulls, seed_offset=args.seed_offset)
    if args.only:
        groups = set(args.only.split(","))
        todo = [c for c in todo if c["group"] in groups]
    from pantojax import InputError

    with contextlib.ExitStack() as stack:
        try:
            submit, where = _workers(args, stack)
        except InputError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        root = (
            Path(args.keep)
            if args.keep
            else Path(stack.enter_context(tempfile.TemporaryDirectory()))
        )
        results = _run(todo, root, args, submit, where)
    truth = _lanes.base(_frame.read_config())
    print()
    print(summarise(results, truth))
    print()
    print(table(results))
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1, default=str) + "\n")
    return 0


def _workers(args, stack):
    """(submit(case, folder) -> future, description): --jobs processes here, or
    the --cluster's workers (each task carrying its case's files)."""
    if args.cluster is None:
        ctx = mp.get_context("spawn")
        # a fresh worker for each case: one that diagnosed case after case kept what each
        # compiled (two workers reached 8.5 and 10 GB after six cases each, and the 2-core
        # machine's 24 GB ran out); the persistent compilation cache keeps the restarts cheap
        fresh = {"max_tasks_per_child": 1} if sys.version_info >= (3, 11) else {}
        ex = stack.enter_context(
            cf.ProcessPoolExecutor(max_workers=args.jobs, mp_context=ctx, **fresh)
        )
        return lambda c, folder: ex.submit(run_case, c, folder), f"{args.jobs} worker(s)"
    from pantojax.studies import cluster

    ex = stack.enter_context(cluster(args.cluster, timeout=args.cluster_timeout, where="--cluster"))
    # this module by its name (not __main__), so that a worker imports it rather than
    # receiving a copy of the function
    here = importlib.import_module("benchmarks.diagnose")
    return lambda c, folder: ex.submit(here.run_packed, c, pack(folder)), ex.describe()


def _run(todo, root, args, submit, where):
    t0 = time.perf_counter()
    print(f"{len(todo)} cases on {where}, seed offset {args.seed_offset} ...",
          flush=True)  # fmt: skip
    results, info = [], {}
    futs = {}
    for b in range(0, len(todo), BATCH):
        batch = todo[b : b + BATCH]
        for c, made in zip(batch, write_cases(batch, root)):
            info[c["name"]] = made
            futs[submit(c, made["folder"])] = c
        print(f"  [{time.perf_counter() - t0:5.0f} s] wrote {b + len(batch)} datasets",
              flush=True)  # fmt: skip
    for fut in cf.as_completed(futs):
        try:
            r = fut.result()
        except Exception as e:  # noqa: BLE001 - a lost worker: that case crashed
            r = dict(_record(futs[fut]), status="traceback", seconds=float("nan"),
                     error=f"worker failed: {type(e).__name__}: {e}")  # fmt: skip
        made = info[r["name"]]
        r.update(detectability=made["detectability"],
                 detectability_each=made["detectability_each"])  # fmt: skip
        results.append(r)
        print(f"  [{time.perf_counter() - t0:5.0f} s] {r['name']}: D={r['detectability']:.1f}"
              f" -> {r.get('verdict', r['status'])} {r.get('named', '')}"
              f" ({r['seconds']:.0f} s)", flush=True)  # fmt: skip
    order = [c["name"] for c in todo]
    results.sort(key=lambda r: order.index(r["name"]))
    print(f"\ntotal {time.perf_counter() - t0:.0f} s")
    return results


if __name__ == "__main__":
    sys.exit(main())
