"""Writing a study's results into a folder: tables as CSV, documents as JSON, figures."""

import os

from .._output import write_json
from ._chapter2 import Chapter2Result
from ._plots import plot_chapter2, plot_grid, plot_sensitivity
from ._results import StudyResult
from ._sensitivity import SensitivityResult


def write_rows(path, rows: list[dict]) -> None:
    """Rows of dicts as a CSV table: the union of their keys as columns, in order of first
    appearance; None as an empty cell."""
    names: list[str] = []
    for r in rows:
        names += [k for k in r if k not in names]
    with open(path, "w") as fh:
        fh.write(",".join(names) + "\n")
        for r in rows:
            fh.write(",".join("" if r.get(k) is None else str(r.get(k)) for k in names) + "\n")


def write_grid(res: StudyResult, out) -> list[str]:
    """grid.csv, grid.json and grid.png; returns their paths."""
    os.makedirs(out, exist_ok=True)
    res.write_csv(os.path.join(out, "grid.csv"))
    res.write_json(os.path.join(out, "grid.json"))
    plot_grid(res, os.path.join(out, "grid.png"))
    return [os.path.join(out, f) for f in ("grid.csv", "grid.json", "grid.png")]


def write_chapter2(res: Chapter2Result, out) -> list[str]:
    """chapter2.json, one CSV per table and the figures; returns their paths."""
    os.makedirs(out, exist_ok=True)
    write_json(os.path.join(out, "chapter2.json"), res.to_json())
    written = ["chapter2.json"]
    for name, rows in res.tables.items():
        write_rows(os.path.join(out, f"{name}.csv"), rows)
        written.append(f"{name}.csv")
    written += plot_chapter2(res, out)
    return [os.path.join(out, w) for w in written]


def write_sensitivity(res: SensitivityResult, out) -> list[str]:
    """sensitivity.json, sensitivity.csv, ranking.csv and the heat maps; returns the paths."""
    os.makedirs(out, exist_ok=True)
    write_json(os.path.join(out, "sensitivity.json"), res.to_json())
    write_rows(os.path.join(out, "sensitivity.csv"), res.rows())
    rank_rows = [
        {"metric": m, "rank": i + 1, **r} for m in res.metrics for i, r in enumerate(res.ranking(m))
    ]
    write_rows(os.path.join(out, "ranking.csv"), rank_rows)
    plot_sensitivity(res, os.path.join(out, "sensitivity.png"))
    names = ("sensitivity.json", "sensitivity.csv", "ranking.csv", "sensitivity.png")
    return [os.path.join(out, f) for f in names]


def write_scale(res: StudyResult, resources: dict, out) -> list[str]:
    """scale.csv and resources.json; returns their paths."""
    os.makedirs(out, exist_ok=True)
    res.write_csv(os.path.join(out, "scale.csv"))
    write_json(os.path.join(out, "resources.json"), resources)
    return [os.path.join(out, f) for f in ("scale.csv", "resources.json")]
