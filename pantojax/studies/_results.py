"""Tidy study results: one row per point, as JSON, CSV or a selection of points."""

import dataclasses
import math

import numpy as np

from .._output import write_json


@dataclasses.dataclass
class StudyResult:
    """Tidy results: one row per study point.

    Attributes:
        columns: name -> array over points: each varied parameter (by its key),
            `frequency_hz`, `amplitude_m`, the metrics, `ok`, `num_steps`,
            `static_contact_force_N`.
        param_keys: the varied keys, in column order.
        settings: how the study was run (height, contact, durations, solver, timing).
        ts: save times of the traces, s (None without traces).
        traces: channel -> (points, len(ts)) array, for the channels asked for.
    """

    columns: dict[str, np.ndarray]
    param_keys: tuple[str, ...]
    settings: dict
    ts: np.ndarray | None = None
    traces: dict[str, np.ndarray] | None = None

    def __len__(self) -> int:
        return len(self.columns["frequency_hz"])

    @property
    def names(self) -> list[str]:
        return list(self.columns)

    def rows(self) -> list[dict]:
        """One dict per point (JSON-ready: NaN becomes None)."""
        return [{k: _py(v[i]) for k, v in self.columns.items()} for i in range(len(self))]

    def to_json(self) -> dict:
        return {"settings": _jsonable(self.settings), "columns": self.names, "rows": self.rows()}

    def write_csv(self, path) -> None:
        with open(path, "w") as fh:
            fh.write(",".join(self.names) + "\n")
            for row in self.rows():
                fh.write(",".join(_csv(row[k]) for k in self.names) + "\n")

    def write_json(self, path) -> None:
        write_json(path, self.to_json())

    def select(self, **match) -> np.ndarray:
        """Indices of the points whose columns equal the given values (keys with dots may
        be passed with '__' instead, e.g. head__B_hc=10.0)."""
        ok = np.ones(len(self), dtype=bool)
        for k, v in match.items():
            col = self.columns[k.replace("__", ".")]
            ok &= np.isclose(col, v, rtol=1e-12, atol=0.0)
        return np.flatnonzero(ok)


def _py(v):
    if isinstance(v, np.bool_ | bool):
        return bool(v)
    if isinstance(v, np.integer):
        return int(v)
    x = float(v)
    return None if not math.isfinite(x) else x


def _csv(v) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "1" if v else "0"
    return repr(v) if isinstance(v, float) else str(v)


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return [_jsonable(v) for v in x.tolist()]
    if isinstance(x, float | np.floating):
        return _py(x)
    if isinstance(x, np.integer):
        return int(x)
    return x
