"""Chapter 2 of the thesis reproduced (Figs. 2.10-2.23), each claim checked."""

import dataclasses
import time
from collections.abc import Callable

import jax.numpy as jnp
import numpy as np

from .._params import Pantograph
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
ADEQUATE_NRMS = 0.10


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
    say = progress or (lambda msg: None)
    t_start = time.perf_counter()
    hc_bc = ("head.B_hc", "frame.B_bc")
    f0, a0 = S.frequency, S.amplitude
    cmp_points = list(S.cases) + [(1.0, a) for a in S.sweep]
    lin_pts = [  # (label, B_hc, B_bc, f, a)
        *[("geometry only", 0.0, 0.0, f, a) for f, a in cmp_points],
        *[(f"head friction {h:g} N", h, 0.0, f0, a0) for h in (0.0, 10.0, 20.0)],
        *[(f"base friction {b:g} Nm", 0.0, b, f0, a0) for b in (0.0, 10.0, 20.0)],
    ]
    stop_pts = [
        *[("full (stops, 10 N, 1 Nm)", 10.0, 1.0, f, a) for f, a in cmp_points],
        ("stops, no friction", 0.0, 0.0, f0, a0),
        *[(f"stops, head friction {h:g} N", h, 1.0, f0, a0) for h in (0.0, 10.0, 20.0)],
        *[(f"stops, base friction {b:g} Nm", 10.0, b, f0, a0) for b in (0.0, 10.0, 20.0)],
    ]
    common = dict(
        height=S.height,
        duration=S.duration,
        settle=S.settle,
        sample_rate=S.sample_rate,
        contact="wire",
        stiffness=S.stiffness,
        damping=S.damping,
        chunk_size=S.chunk_size,
        keep=(*TRACE_CHANNELS, "separation_m"),
    )

    def run(points, suspension):
        cols = list(zip(*points))
        return run_points(
            model,
            frequencies=cols[3],
            amplitudes=cols[4],
            param_sets={hc_bc[0]: cols[1], hc_bc[1]: cols[2]},
            suspension=suspension,
            **common,
        )

    say("nonlinear model, linear head suspension")
    r_lin = run(lin_pts, "linear")
    say("nonlinear model, suspension with stops")
    r_stop = run(stop_pts, "stops")
    say("linear 2-mass model")
    lf, la = zip(*cmp_points)
    ts, lin = linear_runs(
        model,
        height=S.height,
        frequencies=lf,
        amplitudes=la,
        duration=S.duration,
        sample_rate=S.sample_rate,
        contact="wire",
        stiffness=S.stiffness,
        damping=S.damping,
    )

    ts_t, tan = linear_runs(
        model,
        height=S.height,
        frequencies=[c[0] for c in S.cases],
        amplitudes=[c[1] for c in S.cases],
        duration=S.duration,
        sample_rate=S.sample_rate,
        contact="wire",
        stiffness=S.stiffness,
        damping=S.damping,
        head="tangent",
    )

    def find(res, pts, label, f, a):
        for i, p in enumerate(pts):
            if p[0] == label and p[3] == f and p[4] == a:
                return i
        raise KeyError((label, f, a))

    def trace(res, i):
        return {
            k: res.traces[k][i]
            for k in (
                "ram_m",
                "head_m",
                "frame_m",
                "contact_force_N",
                "suspension_force_N",
                "separation_m",
            )
        }

    tables: dict[str, list[dict]] = {}
    traces: dict[str, dict] = {}
    claims: list[dict] = []
    win = ts <= S.window
    late = ts >= S.settle

    # --- Figs. 2.10-2.15 and the adequacy threshold
    rows, curves = [], {}
    variants = (("geometry only", r_lin, lin_pts), ("full (stops, 10 N, 1 Nm)", r_stop, stop_pts))
    for j, (f, a) in enumerate(cmp_points):
        row = {"frequency_hz": f, "amplitude_m": a}
        for name, res, pts in variants:
            i = find(res, pts, name, f, a)
            short = "geometry" if name.startswith("geometry") else "full"
            row[f"nrms_head_{short}_window"] = float(
                nrms(res.traces["head_m"][i], lin["head_m"][j], win)
            )
            row[f"nrms_head_{short}_late"] = float(
                nrms(res.traces["head_m"][i], lin["head_m"][j], late)
            )
            row[f"nrms_contact_force_{short}_window"] = float(
                nrms(res.traces["contact_force_N"][i], lin["contact_force_N"][j], win)
            )
            row[f"loss_of_contact_{short}"] = _py(res.columns["loss_of_contact_fraction"][i])
            if j < len(S.cases):
                curves.setdefault(f"{f:g} Hz, {a * 100:g} cm", {})[short] = trace(res, i)
        row["loss_of_contact_linear"] = _linear_metrics(ts, lin, j, S.settle)[
            "loss_of_contact_fraction"
        ]
        if j < len(S.cases):
            i = find(r_stop, stop_pts, "full (stops, 10 N, 1 Nm)", f, a)
            # the tangent of the stop law at rest: what small motions with stops see
            row["nrms_head_full_vs_tangent_window"] = float(
                nrms(r_stop.traces["head_m"][i], tan["head_m"][j], win)
            )
            curves[f"{f:g} Hz, {a * 100:g} cm"]["linear"] = {k: lin[k][j] for k in lin}
            curves[f"{f:g} Hz, {a * 100:g} cm"]["tangent"] = {k: tan[k][j] for k in tan}
        rows.append(row)
    tables["model_comparison"] = rows[: len(S.cases)]
    tables["adequacy_sweep"] = rows[len(S.cases) :]
    traces["model_comparison"] = {"ts": ts, "curves": curves}
    sweep = tables["adequacy_sweep"]
    amps = np.array([r["amplitude_m"] for r in sweep])

    def first_over(col):
        v = np.array([r[col] for r in sweep])
        over = np.flatnonzero(v >= ADEQUATE_NRMS)
        return float(amps[over[0]]) if over.size else None

    def stays_over(col):
        v = np.array([r[col] for r in sweep])
        under = np.flatnonzero(v < ADEQUATE_NRMS)
        if under.size == 0:
            return float(amps[0])
        return float(amps[under[-1] + 1]) if under[-1] + 1 < amps.size else None

    threshold = {
        "criterion": (
            f"normalised RMS difference of the head trajectory (nonlinear minus "
            f"linear, over the RMS of the linear one) below {ADEQUATE_NRMS:g}, "
            f"over the first {S.window:g} s from rest at 1 Hz"
        ),
        "first_inadequate_m": {
            "geometry_only": first_over("nrms_head_geometry_window"),
            "full": first_over("nrms_head_full_window"),
        },
        "inadequate_from_m": {
            "geometry_only": stays_over("nrms_head_geometry_window"),
            "full": stays_over("nrms_head_full_window"),
        },
        "late_window_first_inadequate_m": {
            "geometry_only": first_over("nrms_head_geometry_late"),
            "full": first_over("nrms_head_full_late"),
        },
        "thesis": "the linear model stops being adequate at about 20 cm (1 Hz)",
    }
    one_cm = next(r for r in sweep if abs(r["amplitude_m"] - 0.01) < 1e-9)
    thirty = next(r for r in sweep if abs(r["amplitude_m"] - 0.30) < 1e-9)
    claims.append(
        {
            "figure": "2.10, 2.13-2.15",
            "thesis": "the linear model represents the response well at small excursions "
            "(1 cm) but no longer at large ones (30 cm) at 1 Hz",
            "measured": (
                f"head NRMS over the first {S.window:g} s, geometry only: "
                f"{one_cm['nrms_head_geometry_window']:.3f} at 1 cm, "
                f"{thirty['nrms_head_geometry_window']:.3f} at 30 cm; full model "
                f"{one_cm['nrms_head_full_window']:.3f} / "
                f"{thirty['nrms_head_full_window']:.3f}"
            ),
            "agrees": bool(
                one_cm["nrms_head_geometry_window"] < ADEQUATE_NRMS
                and thirty["nrms_head_geometry_window"] >= ADEQUATE_NRMS
            ),
        }
    )

    # --- Figs. 2.16-2.17: stops against a linear suspension
    i_s = find(r_stop, stop_pts, "stops, no friction", f0, a0)
    i_l = find(r_lin, lin_pts, "geometry only", f0, a0)
    tables["stops"] = [
        _metric_row("stops", r_stop, i_s),
        _metric_row("linear suspension", r_lin, i_l),
    ]
    traces["stops"] = {
        "ts": ts,
        "curves": {"stops": trace(r_stop, i_s), "linear suspension": trace(r_lin, i_l)},
    }
    st_, li_ = tables["stops"]
    claims.append(
        {
            "figure": "2.16",
            "thesis": "with stops, longer periods of loss of contact and larger displacements "
            "than with a linear suspension (1 Hz, 10 cm)",
            "measured": (
                f"loss-of-contact fraction {st_['loss_of_contact_fraction']:.3f} "
                f"(stops) vs {li_['loss_of_contact_fraction']:.3f} (linear); largest "
                f"separation {st_['separation_max_m'] * 100:.1f} vs "
                f"{li_['separation_max_m'] * 100:.1f} cm"
            ),
            "agrees": bool(
                st_["loss_of_contact_fraction"] > li_["loss_of_contact_fraction"]
                and st_["separation_max_m"] > li_["separation_max_m"]
            ),
        }
    )
    ratio = st_["contact_force_peak_N"] / li_["contact_force_peak_N"]
    claims.append(
        {
            "figure": "2.17",
            "thesis": "the stop suspension's contact force is larger, yet not too different "
            "from the linear case",
            "measured": (
                f"peak contact force {st_['contact_force_peak_N']:.0f} N (stops) vs "
                f"{li_['contact_force_peak_N']:.0f} N (linear), ratio {ratio:.2f}"
            ),
            "agrees": bool(1.0 < ratio < 1.5),
        }
    )

    # --- Figs. 2.18-2.21: Coulomb friction
    for name, label, unit, vals, key in (
        ("head_friction", "head friction", "N", (0.0, 10.0, 20.0), "2.18-2.19"),
        ("base_friction", "base friction", "Nm", (0.0, 10.0, 20.0), "2.20-2.21"),
    ):
        rows, curves = [], {}
        for v in vals:
            i = find(r_lin, lin_pts, f"{label} {v:g} {unit}", f0, a0)
            rows.append(_metric_row(f"{label} {v:g} {unit}", r_lin, i, suspension="linear"))
            curves[f"{v:g} {unit}"] = trace(r_lin, i)
        for v in vals:
            i = find(r_stop, stop_pts, f"stops, {label} {v:g} {unit}", f0, a0)
            rows.append(_metric_row(f"stops, {label} {v:g} {unit}", r_stop, i, suspension="stops"))
        tables[name] = rows
        traces[name] = {"ts": ts, "curves": curves}
    hf = [r["contact_force_peak_N"] for r in tables["head_friction"]]
    hfs = [r["contact_force_peak_N"] for r in tables["head_friction"][3:]]
    claims.append(
        {
            "figure": "2.19",
            "thesis": "head-suspension Coulomb friction causes larger contact-force spikes",
            "measured": (
                f"peak contact force {hf[0]:.0f} / {hf[1]:.0f} / {hf[2]:.0f} N at "
                f"0 / 10 / 20 N (linear suspension); {hfs[0]:.0f} / {hfs[1]:.0f} / "
                f"{hfs[2]:.0f} N with stops"
            ),
            "agrees": bool(hf[0] < hf[1] < hf[2]),
        }
    )
    bf = [r["contact_force_peak_N"] for r in tables["base_friction"][:3]]
    spread = (max(bf) - min(bf)) / np.mean(bf)
    claims.append(
        {
            "figure": "2.20-2.21",
            "thesis": "base-pivot friction 0 / 10 / 20 Nm has little effect; contact-force "
            "peaks are about 1000 N for all",
            "measured": (
                f"peak contact force {bf[0]:.0f} / {bf[1]:.0f} / {bf[2]:.0f} N "
                f"(spread {spread * 100:.0f} % of the mean)"
            ),
            "agrees": bool(spread < 0.15 and all(600.0 < b < 1500.0 for b in bf)),
        }
    )

    # --- Figs. 2.22-2.23: all baseline nonlinearities
    i_b = find(r_stop, stop_pts, "full (stops, 10 N, 1 Nm)", f0, a0)
    j_b = cmp_points.index((f0, a0))
    lin_row = {
        "case": "linear 2-mass model",
        "frequency_hz": f0,
        "amplitude_m": a0,
        **_linear_metrics(ts, lin, j_b, S.settle),
        "ok": True,
    }
    tables["baseline"] = [
        _metric_row("baseline nonlinearities", r_stop, i_b),
        _metric_row("geometry only", r_lin, i_l),
        lin_row,
    ]
    traces["baseline"] = {
        "ts": ts,
        "curves": {
            "baseline nonlinearities": trace(r_stop, i_b),
            "linear 2-mass model": {k: lin[k][j_b] for k in lin},
        },
    }
    b, g, ln = tables["baseline"]
    claims.append(
        {
            "figure": "2.22-2.23",
            "thesis": "the baseline nonlinearities together compound the undesirable response "
            "and give large contact forces",
            "measured": (
                f"loss of contact {b['loss_of_contact_fraction']:.3f} (baseline) vs "
                f"{ln['loss_of_contact_fraction']:.3f} (linear model), "
                f"{g['loss_of_contact_fraction']:.3f} (geometry only); peak contact "
                f"force {b['contact_force_peak_N']:.0f} vs "
                f"{ln['contact_force_peak_N']:.0f} / {g['contact_force_peak_N']:.0f} N"
            ),
            "agrees": bool(
                b["loss_of_contact_fraction"] > ln["loss_of_contact_fraction"]
                and b["contact_force_peak_N"] > ln["contact_force_peak_N"]
            ),
        }
    )
    info = {
        **dataclasses.asdict(S),
        "elapsed_s": time.perf_counter() - t_start,
        "all_ok": bool(r_lin.settings["all_ok"] and r_stop.settings["all_ok"]),
    }
    return Chapter2Result(tables, claims, threshold, traces, info)
