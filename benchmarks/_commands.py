"""Wall times of the project's commands, each in a fresh process, for `benchmarks.sweep`:
the main fit, the 1000-set study and (on request, it takes minutes) the diagnosis."""

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def _run(argv: list[str]) -> tuple[float, dict | None, str]:
    """(wall s, the command's --json document or None, the end of its stderr)."""
    t = time.perf_counter()
    proc = subprocess.run([sys.executable, *argv], capture_output=True, text=True, check=False)
    wall = time.perf_counter() - t
    try:
        doc = json.loads(proc.stdout) if proc.returncode == 0 else None
    except json.JSONDecodeError:
        doc = None
    return wall, doc, proc.stderr[-400:]


def time_commands(row, *, quick: bool, diagnose: bool) -> dict:
    """Time the commands; `row(name, seconds, err_mm=None, note="")` prints each line.
    Returns {name: wall seconds} for the summary."""
    out = {}
    with tempfile.TemporaryDirectory(prefix="pantojax-bench-") as tmp:
        tmp = Path(tmp)
        fit = ["-m", "fit", "--config", "bs129.yaml", "--no-figures", "--json", "--quiet"]
        wall, doc, err = _run([*fit, "--out", str(tmp / "fit"), "--overwrite"])
        if doc is None:
            row("python -m fit --config bs129.yaml", wall, note=f"FAILED: {err}")
        else:
            vals = ", ".join(f"{k} {v['value']:.6g}" for k, v in doc["parameters"].items())
            opt = doc["optimiser"]["seconds"]
            row("python -m fit --config bs129.yaml", wall, note=f"optimiser {opt:.1f} s; {vals}")
            out["fit"] = wall
        n = 100 if quick else 1000
        study = ["-m", "pantojax", "study", "scale", "--config", "bs129.yaml", "--n", str(n)]
        wall, doc, err = _run([*study, "--json", "--out", str(tmp / "study")])
        note = f"FAILED: {err}" if doc is None else _study_note(doc)
        row(f"python -m pantojax study scale --n {n} (x 17 freq)", wall, note=note)
        if doc is not None:
            out[f"study_{n}"] = wall
        if diagnose:
            d = ["-m", "fit", "diagnose", "--config", "bs129.yaml", "--json", "--quiet"]
            wall, doc, err = _run([*d, "--out", str(tmp / "diagnose")])
            row(
                "python -m fit diagnose --config bs129.yaml",
                wall,
                note="FAILED: " + err if doc is None else "",
            )
            if doc is not None:
                out["diagnose"] = wall
    return out


def _study_note(doc: dict) -> str:
    res = doc.get("resources") or {}
    parts = [f"{k} {res[k]:.3g}" for k in ("elapsed_s", "points_per_s", "peak_rss_mb") if k in res]
    return "; ".join(parts)
