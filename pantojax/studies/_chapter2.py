"""Chapter 2 of the thesis reproduced (Figs. 2.10-2.23): the solves, the tables and traces
of each study; the thesis's claims are checked one function each in `_claims`."""

import dataclasses
import time
from collections.abc import Callable

import jax.numpy as jnp
import numpy as np

from .._params import Pantograph
from . import _claims
from ._linear import linear_runs, nrms
from ._points import (
    METRICS,
    TRACE_CHANNELS,
    WIRE_DAMPING,
    WIRE_STIFFNESS,
    sharp_metrics,
)
from ._results import StudyResult, _jsonable, _py
from ._run import run_points

CH2_CASES = ((1.0, 0.01), (3.0, 0.01), (5.0, 0.01), (1.0, 0.10), (1.0, 0.20), (1.0, 0.30))
CH2_SWEEP = tuple(round(0.01 * i, 2) for i in range(1, 31))  # 1 Hz, 1 ... 30 cm


@dataclasses.dataclass(frozen=True)
class Chapter2Settings:
    """How the Chapter 2 studies are run (docs/studies.md justifies each choice).

    The disturbance is a sinusoidal wire displacement ("displacement input") pressed on
    the head through a one-sided contact of `stiffness` and `damping`; runs start from
    static rest at `height`. Metrics use t >= settle; the linear-model comparison uses the
    head trajectory over the first `window` seconds (a few cycles from rest, as the
    thesis's figures show) and, as a check, over [settle, duration].
    """

    height: float = 2.0
    stiffness: float = WIRE_STIFFNESS
    damping: float = WIRE_DAMPING
    duration: float = 10.0
    settle: float = 1.0
    window: float = 3.0
    sample_rate: float = 1000.0
    frequency: float = 1.0  # Hz, Figs. 2.16-2.23
    amplitude: float = 0.10  # m, Figs. 2.16-2.23
    chunk_size: int = 16
    sweep: tuple[float, ...] = CH2_SWEEP
    cases: tuple[tuple[float, float], ...] = CH2_CASES


@dataclasses.dataclass
class Chapter2Result:
    """Tables, claims and traces of the Chapter 2 studies.

    Attributes:
        tables: study name -> list of rows (dicts).
        claims: one dict per checked thesis statement: figure, thesis (the statement),
            measured (what this model gives), agrees (bool).
        threshold: the linear-model adequacy summary (criterion, excursions found).
        traces: figure name -> {"ts": ..., curve label -> channel -> array}.
        settings: the `Chapter2Settings` and run times.
    """

    tables: dict[str, list[dict]]
    claims: list[dict]
    threshold: dict
    traces: dict
    settings: dict

    def to_json(self) -> dict:
        return _jsonable(
            {
                "settings": self.settings,
                "threshold": self.threshold,
                "claims": self.claims,
                "tables": self.tables,
            }
        )


def _metric_row(label: str, res: StudyResult, i: int, **extra) -> dict:
    row = {"case": label, **extra}
    row["frequency_hz"] = float(res.columns["frequency_hz"][i])
    row["amplitude_m"] = float(res.columns["amplitude_m"][i])
    for k in res.param_keys:
        row[k] = float(res.columns[k][i])
    for m in METRICS:
        row[m] = _py(res.columns[m][i])
    row["ok"] = bool(res.columns["ok"][i])
    return row


def _linear_metrics(ts, ch, i, settle) -> dict:
    mask = ts >= settle
    sub = {k: jnp.asarray(v[i]) for k, v in ch.items()}
    sub["head_rel_m"] = sub["head_m"] - sub["frame_m"]
    p0 = 0.0
    if "separation_m" in ch:
        p0 = jnp.asarray(ch["ram_m"][i] - ch["head_m"][i] - ch["separation_m"][i])
    met = sharp_metrics(sub, jnp.asarray(mask), "wire" if "separation_m" in ch else "spring", p0)
    return {k: _py(v) for k, v in met.items()}


FULL = "full (stops, 10 N, 1 Nm)"
GEOMETRY = "geometry only"
_TRACE_KEYS = (
    "ram_m",
    "head_m",
    "frame_m",
    "contact_force_N",
    "suspension_force_N",
    "separation_m",
)


@dataclasses.dataclass(frozen=True)
class _Runs:
    """Every solve of the Chapter 2 studies. Points are (label, B_hc, B_bc, f, a): `lin`
    with the linear head suspension, `stop` with the stops; `linear` and `tangent` are the
    2-mass model (nominal and tangent head spring) over `compared` and the cases."""

    settings: Chapter2Settings
    compared: list[tuple[float, float]]
    points: dict[str, list[tuple]]
    results: dict[str, StudyResult]
    ts: np.ndarray
    linear: dict[str, np.ndarray]
    tangent: dict[str, np.ndarray]

    def index(self, which: str, label: str, f: float, a: float) -> int:
        for i, p in enumerate(self.points[which]):
            if p[0] == label and p[3] == f and p[4] == a:
                return i
        raise KeyError((label, f, a))

    def trace(self, which: str, i: int) -> dict:
        return {k: self.results[which].traces[k][i] for k in _TRACE_KEYS}

    def row(self, which: str, label: str, case: str | None = None, **extra) -> dict:
        """The metric row of point `label` at the settings' frequency and amplitude."""
        S = self.settings
        i = self.index(which, label, S.frequency, S.amplitude)
        return _metric_row(case or label, self.results[which], i, **extra)


def _study_points(S: Chapter2Settings):
    """(compared, lin points, stop points): Sec. 2.6 adds one nonlinearity at a time."""
    f0, a0 = S.frequency, S.amplitude
    compared = list(S.cases) + [(1.0, a) for a in S.sweep]
    lin_pts = [  # (label, B_hc, B_bc, f, a)
        *[(GEOMETRY, 0.0, 0.0, f, a) for f, a in compared],
        *[(f"head friction {h:g} N", h, 0.0, f0, a0) for h in (0.0, 10.0, 20.0)],
        *[(f"base friction {b:g} Nm", 0.0, b, f0, a0) for b in (0.0, 10.0, 20.0)],
    ]
    stop_pts = [
        *[(FULL, 10.0, 1.0, f, a) for f, a in compared],
        ("stops, no friction", 0.0, 0.0, f0, a0),
        *[(f"stops, head friction {h:g} N", h, 1.0, f0, a0) for h in (0.0, 10.0, 20.0)],
        *[(f"stops, base friction {b:g} Nm", 10.0, b, f0, a0) for b in (0.0, 10.0, 20.0)],
    ]
    return compared, lin_pts, stop_pts


def _solve_all(model: Pantograph, S: Chapter2Settings, say) -> _Runs:
    compared, lin_pts, stop_pts = _study_points(S)
    wire = dict(contact="wire", stiffness=S.stiffness, damping=S.damping)
    times = dict(height=S.height, duration=S.duration, sample_rate=S.sample_rate)

    def run(points, suspension):
        cols = list(zip(*points))
        return run_points(
            model,
            frequencies=cols[3],
            amplitudes=cols[4],
            param_sets={"head.B_hc": cols[1], "frame.B_bc": cols[2]},
            suspension=suspension,
            settle=S.settle,
            chunk_size=S.chunk_size,
            keep=(*TRACE_CHANNELS, "separation_m"),
            **times,
            **wire,
        )

    say("nonlinear model, linear head suspension")
    r_lin = run(lin_pts, "linear")
    say("nonlinear model, suspension with stops")
    r_stop = run(stop_pts, "stops")
    say("linear 2-mass model")
    lf, la = zip(*compared)
    ts, lin = linear_runs(model, frequencies=lf, amplitudes=la, **times, **wire)
    cf, ca = [c[0] for c in S.cases], [c[1] for c in S.cases]
    _, tan = linear_runs(model, frequencies=cf, amplitudes=ca, head="tangent", **times, **wire)
    return _Runs(
        S,
        compared,
        {"lin": lin_pts, "stop": stop_pts},
        {"lin": r_lin, "stop": r_stop},
        ts,
        lin,
        tan,
    )


def _comparison_row(R: _Runs, j: int, win, late) -> dict:
    """Nonlinear (geometry only; full) against the linear model at compared point j."""
    S, (f, a) = R.settings, R.compared[j]
    row = {"frequency_hz": f, "amplitude_m": a}
    for which, label, short in (("lin", GEOMETRY, "geometry"), ("stop", FULL, "full")):
        res, i = R.results[which], R.index(which, label, f, a)
        head, force = res.traces["head_m"][i], res.traces["contact_force_N"][i]
        row[f"nrms_head_{short}_window"] = float(nrms(head, R.linear["head_m"][j], win))
        row[f"nrms_head_{short}_late"] = float(nrms(head, R.linear["head_m"][j], late))
        row[f"nrms_contact_force_{short}_window"] = float(
            nrms(force, R.linear["contact_force_N"][j], win)
        )
        row[f"loss_of_contact_{short}"] = _py(res.columns["loss_of_contact_fraction"][i])
    row["loss_of_contact_linear"] = _linear_metrics(R.ts, R.linear, j, S.settle)[
        "loss_of_contact_fraction"
    ]
    if j < len(S.cases):
        i = R.index("stop", FULL, f, a)
        # the tangent of the stop law at rest: what small motions with stops see
        row["nrms_head_full_vs_tangent_window"] = float(
            nrms(R.results["stop"].traces["head_m"][i], R.tangent["head_m"][j], win)
        )
    return row


def _comparison_curves(R: _Runs) -> dict:
    """Figs. 2.10-2.15: per case, the geometry-only, full, linear and tangent traces."""
    curves = {}
    for j, (f, a) in enumerate(R.settings.cases):
        curves[f"{f:g} Hz, {a * 100:g} cm"] = {
            "geometry": R.trace("lin", R.index("lin", GEOMETRY, f, a)),
            "full": R.trace("stop", R.index("stop", FULL, f, a)),
            "linear": {k: R.linear[k][j] for k in R.linear},
            "tangent": {k: R.tangent[k][j] for k in R.tangent},
        }
    return curves


def _friction_tables(R: _Runs, tables: dict, traces: dict) -> None:
    """Figs. 2.18-2.21: head and base Coulomb friction, linear suspension then stops."""
    f0, a0 = R.settings.frequency, R.settings.amplitude
    for name, label, unit in (
        ("head_friction", "head friction", "N"),
        ("base_friction", "base friction", "Nm"),
    ):
        vals = (0.0, 10.0, 20.0)
        rows = [R.row("lin", f"{label} {v:g} {unit}", suspension="linear") for v in vals]
        rows += [R.row("stop", f"stops, {label} {v:g} {unit}", suspension="stops") for v in vals]
        curves = {
            f"{v:g} {unit}": R.trace("lin", R.index("lin", f"{label} {v:g} {unit}", f0, a0))
            for v in vals
        }
        tables[name] = rows
        traces[name] = {"ts": R.ts, "curves": curves}


def _baseline(R: _Runs) -> tuple[list[dict], dict]:
    """Figs. 2.22-2.23: all baseline nonlinearities against geometry only and the linear
    2-mass model."""
    S = R.settings
    j = R.compared.index((S.frequency, S.amplitude))
    lin_row = {
        "case": "linear 2-mass model",
        "frequency_hz": S.frequency,
        "amplitude_m": S.amplitude,
        **_linear_metrics(R.ts, R.linear, j, S.settle),
        "ok": True,
    }
    rows = [R.row("stop", FULL, "baseline nonlinearities"), R.row("lin", GEOMETRY), lin_row]
    i_b = R.index("stop", FULL, S.frequency, S.amplitude)
    curves = {
        "baseline nonlinearities": R.trace("stop", i_b),
        "linear 2-mass model": {k: R.linear[k][j] for k in R.linear},
    }
    return rows, {"ts": R.ts, "curves": curves}


def chapter2(
    model: Pantograph,
    settings: Chapter2Settings = Chapter2Settings(),
    progress: Callable[[str], None] | None = None,
) -> Chapter2Result:
    """Run the Chapter 2 studies: nonlinear against linear model (Figs. 2.10-2.15 and
    the excursion where the linear model stops being adequate), head suspension with stops
    against a linear one (2.16-2.17), head and base Coulomb friction (2.18-2.21), all
    baseline nonlinearities (2.22-2.23).

    Isolation, as Sec. 2.6 adds one nonlinearity at a time: "geometry only" is the
    nonlinear frame with the linear suspension and no Coulomb friction; the friction
    studies use the linear suspension with the other friction off (and are repeated with
    the stops as a check); "baseline" is frame geometry + stops + 10 N + 1 Nm.
    """
    S = settings
    t_start = time.perf_counter()
    R = _solve_all(model, S, progress or (lambda msg: None))
    win, late = R.ts <= S.window, R.ts >= S.settle
    rows = [_comparison_row(R, j, win, late) for j in range(len(R.compared))]
    tables = {"model_comparison": rows[: len(S.cases)], "adequacy_sweep": rows[len(S.cases) :]}
    traces = {"model_comparison": {"ts": R.ts, "curves": _comparison_curves(R)}}
    tables["stops"] = [
        R.row("stop", "stops, no friction", "stops"),
        R.row("lin", GEOMETRY, "linear suspension"),
    ]
    i_s = R.index("stop", "stops, no friction", S.frequency, S.amplitude)
    i_l = R.index("lin", GEOMETRY, S.frequency, S.amplitude)
    traces["stops"] = {
        "ts": R.ts,
        "curves": {"stops": R.trace("stop", i_s), "linear suspension": R.trace("lin", i_l)},
    }
    _friction_tables(R, tables, traces)
    tables["baseline"], traces["baseline"] = _baseline(R)
    sweep = tables["adequacy_sweep"]
    threshold = _claims.adequacy_threshold(sweep, window=S.window)
    claims = [
        _claims.linear_adequacy(sweep, window=S.window),
        *_claims.stops(tables["stops"]),
        _claims.head_friction(tables["head_friction"]),
        _claims.base_friction(tables["base_friction"]),
        _claims.baseline(tables["baseline"]),
    ]
    info = {
        **dataclasses.asdict(S),
        "elapsed_s": time.perf_counter() - t_start,
        "all_ok": bool(all(r.settings["all_ok"] for r in R.results.values())),
    }
    return Chapter2Result(tables, claims, threshold, traces, info)
