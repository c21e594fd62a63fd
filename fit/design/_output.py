"""The design folder: plan.yaml (runs in the dataset manifest's terms), the ram traces of
any multi-sine or chirp, design.json and a figure, written into a fresh temporary folder
that is renamed into place at the end, so a failure leaves nothing half-written."""

import json
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np
import yaml

from pantojax import InputError

TRACE_RATE_HZ = 1000.0  # ram trace files: samples per second


def planned_runs(cands, kept, counts, spec) -> list:
    """One manifest-like entry per run to make (a repeated candidate gives several)."""
    runs, n = [], 0
    for j in np.flatnonzero(counts):
        c = cands[kept[j]]
        for _ in range(int(counts[j])):
            n += 1
            ident = c.ident(n)
            trace = f"ram/{ident}.csv" if c.kind != "sine" else None
            entry = c.to_manifest(ident, trace)
            entry["role"] = spec.role(c.nominal_hz)
            runs.append((c, entry))
    return runs


def plan_document(runs, *, config: str, height: float, spec, settle_s: float, doc) -> dict:
    return {
        "format": "pantojax-plan/1",
        "description": "rig runs planned by python -m fit design: record each as one run of a"
        " pantojax-traces/1 dataset (the entries below are its manifest's runs)",
        "config": config,
        "operating_height_m": height,
        "total_test_time_s": float(sum(e["duration_s"] for _, e in runs)),
        "run_up_s": settle_s,
        "fit_windows": {
            "length_s": spec.window_s,
            "per_run": spec.windows_per_run,
            "skip_s": spec.skip_s,
            "note": "the predicted standard errors assume the fit cuts these windows",
        },
        "predicted_relative_stderr": doc["plan"]["predicted"]["relative_stderr"],
        "runs": [e for _, e in runs],
    }


def _trace_csv(c, ident: str, run_up_s: float) -> str:
    t = np.arange(int(round((run_up_s + c.duration_s) * TRACE_RATE_HZ)) + 1) / TRACE_RATE_HZ
    lines = [
        f"# ram command for planned run {ident}: {c.label} (python -m fit design);"
        f" t_s from the start of the motion; record from t_s = {run_up_s:g} s (the run-up)",
        "t_s,ram_m",
    ]
    lines += [f"{a:.6f},{b:.9f}" for a, b in zip(t, c.ram(t, run_up_s))]
    return "\n".join(lines) + "\n"


def write_folder(out: Path, *, plan: dict, runs, doc: dict, figure, run_up_s: float) -> None:
    """Write everything into a temporary sibling of `out`, then rename it to `out`."""
    parent = out.parent
    parent.mkdir(parents=True, exist_ok=True)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise InputError(f"{out} appeared while the design ran; nothing written", where="--out")
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=parent))
    try:
        (tmp / "plan.yaml").write_text(yaml.safe_dump(plan, sort_keys=False))
        for c, e in runs:
            if "ram_trace" in e:
                f = tmp / e["ram_trace"]
                f.parent.mkdir(exist_ok=True)
                f.write_text(_trace_csv(c, e["id"], run_up_s))
        figure(tmp / "design.png")
        (tmp / "design.json").write_text(json.dumps(doc, indent=2, allow_nan=False) + "\n")
        if out.exists():
            out.rmdir()  # empty (checked above)
        os.rename(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def figure(path: Path, *, names, rows: dict, cand_table, plan_counts):
    """Left: predicted relative stderr per parameter for each design; right: the sine
    candidates' information about the worst-determined combination per second, over
    frequency, one line per amplitude, planned runs marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4.2))
    x = np.arange(len(names))
    w = 0.8 / max(len(rows), 1)
    for k, (label, rel) in enumerate(rows.items()):
        a1.bar(x + k * w, [rel[n] for n in names], w, label=label)
    a1.set_xticks(x + w * (len(rows) - 1) / 2, names)
    a1.set_yscale("log")
    a1.set_ylabel("predicted relative stderr")
    a1.legend(fontsize=8)
    for amp in sorted({r["amplitude_m"] for r in cand_table if r["kind"] == "sine"}):
        sel = [r for r in cand_table if r["kind"] == "sine" and r["amplitude_m"] == amp]
        sel.sort(key=lambda r: r["frequencies_hz"][0])
        a2.semilogy(
            [r["frequencies_hz"][0] for r in sel],
            [r["weak_info_per_s"] for r in sel],
            "o-",
            ms=3,
            label=f"sine {amp * 1e3:g} mm",
        )
    for r, n in zip(cand_table, plan_counts):
        if n:
            a2.plot([r["frequencies_hz"][-1]], [r["weak_info_per_s"]], "k*", ms=11)
    a2.set_xlabel("frequency, Hz (chirps and multi-sines at their highest)")
    a2.set_ylabel("information about the weakest combination, 1/s")
    a2.set_title("candidates (* planned)", fontsize=9)
    a2.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
