"""Vmapped studies: grids over parameters x frequency x amplitude, the linear 2-mass model
driven like the nonlinear one, the Chapter 2 reproductions and gradient sensitivities.

A study point is (parameter values, frequency, amplitude). Points are solved in fixed-size
chunks: each chunk is one vmapped, jit-compiled diffrax solve that returns only the
metrics (and, if asked, a few traces), so memory stays bounded by the chunk size and a
study of any length compiles once (the last chunk is padded by repeating its last point).

Metrics are computed on the samples at t >= `settle`:

    loss_of_contact_fraction  time fraction without contact: wire above the head
                              (one-sided wire) or F_c < 0 (two-sided contacts: the
                              fraction in which a real wire would have let go)
    contact_force_peak_N, contact_force_std_N, contact_force_mean_N, contact_force_min_N
    separation_max_m          largest gap, wire above head (one-sided wire only)
    frame_peak_m              largest |control-bar displacement| from rest
    head_rel_peak_m           largest |relative head displacement| from rest
    suspension_force_peak_N   largest compressive force across the head suspension
"""

import dataclasses
import json
import math
import time
from collections.abc import Callable, Mapping, Sequence

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._config import config_value_names, leaf_getter
from ._custom_types import Array
from ._errors import InputError
from ._linear import linearise
from ._loads import Load, RamLoad, Sine, WireLoad
from ._output import atomic_target
from ._params import Pantograph, _f
from ._rig import Effect, EffectTerms, make_field
from ._simulate import SolverOptions, observe
from ._smooth import smooth_step
from ._static import calibrate_preten, static_suspension_force, uplift
from ._suspension import rest_deflection, spring_force

CONTACTS = ("wire", "spring", "rig")
SUSPENSIONS = ("stops", "linear")
LOAD_KEYS = {"wire.stiffness": "N/m", "wire.damping": "Ns/m", "operating.height": "m"}
METRICS = (
    "loss_of_contact_fraction",
    "contact_force_peak_N",
    "contact_force_std_N",
    "contact_force_mean_N",
    "contact_force_min_N",
    "separation_max_m",
    "frame_peak_m",
    "head_rel_peak_m",
    "suspension_force_peak_N",
)
TRACE_CHANNELS = (
    "ram_m",
    "head_m",
    "frame_m",
    "head_rel_m",
    "contact_force_N",
    "suspension_force_N",
)

# Compilations of the chunked solve; tests check that a chunked study compiles once.
TRACE_COUNT = {"chunk": 0, "linear": 0, "sensitivity": 0}

# The default contact: a stiff "displacement input" wire, 100 kN/m with 700 N s/m (damping
# ratio 0.3 on the head mass, restitution about 0.37). docs/studies.md shows the scan over
# stiffness and damping that chose it: it reproduces the thesis's ~1000 N contact-force
# peaks at 1 Hz, 10 cm and responds regularly, where softer or undamped contacts fling the
# constant-force pantograph off the wire in a chaotic, bistable way.
WIRE_STIFFNESS = 1.0e5
WIRE_DAMPING = 700.0


def study_keys() -> dict[str, str]:
    """Every key a study may vary -> its unit: config keys ('head.B_hc', 'environment.g')
    and the load's own ('wire.stiffness', 'wire.damping', 'operating.height')."""
    out = {}
    for sec, keys in config_value_names().items():
        if sec == "operating":
            continue
        for k, unit in keys.items():
            out[f"{sec}.{k}"] = unit
    out.update(LOAD_KEYS)
    return out


def check_keys(keys: Sequence[str], where: str = "params") -> None:
    allowed = study_keys()
    for k in keys:
        if k not in allowed:
            import difflib

            close = difflib.get_close_matches(k, list(allowed), n=1)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise InputError(
                f"{k!r} is not a parameter{hint} (expected section.key, one of: "
                f"{', '.join(allowed)})",
                where=where,
            )


# --------------------------------------------------------------------------------------
# Loads and model variants used by the studies (small additions, never a copy of the model)


class SpringContact(Load):
    """A two-sided linear contact spring (stiffness k, damping c) on the full head mass m_h,
    whose far end moves by `wire(t)`: the load under which the linear 2-mass model is a
    linear model. F_c = F_c0 + k (dy_h - w) + c (dy_h' - w')."""

    wire: Sine
    stiffness: Array = eqx.field(converter=_f)  # N/m
    damping: Array = eqx.field(converter=_f, default=0.0)  # N s/m

    def input(self, t):
        w, wd = self.wire(t)
        return jnp.reshape(w, ()), jnp.reshape(wd, ())

    def contact_force(self, t, dyh, dyh_dot, F_c0, model, shift=0.0, shift_rate=0.0):
        w, wd = self.input(t)
        return (
            F_c0 + self.stiffness * (dyh - w - shift) + self.damping * (dyh_dot - wd - shift_rate)
        )


class LinearSuspension(Effect):
    """Replaces the stop law (3.1) by the linear break-away spring K_h at the same preload:
    F_h = F_h0 - K_h (z - z_rest), where F_h0 is the static suspension force at `height` and
    z_rest the stop law's rest deflection, so the rest state is unchanged (Figs. 2.16-2.17).
    Adds the difference as a suspension force; damping and Coulomb friction are kept."""

    height: Array = eqx.field(converter=_f)  # m, the operating height the preload is for

    def terms(self, model, kin, a, F_h, F_c) -> EffectTerms:
        Fh0 = static_suspension_force(model, self.height)
        z_rest = rest_deflection(model.head, Fh0)
        linear = Fh0 - model.head.Kh * (kin.z - z_rest)
        z = jnp.zeros(())
        return EffectTerms(z, z, linear - spring_force(model.head, kin.z), z, z, jnp.zeros((0,)))


def make_load(contact: str, frequency, amplitude, stiffness, damping=0.0) -> Load:
    """The load of a study point: a sine of `amplitude` (m) at `frequency` (Hz) through a
    one-sided wire, a two-sided spring, or the test rig's ram (its own K_f, c_f, m_red)."""
    sig = Sine(amplitude, frequency)
    if contact == "wire":
        return WireLoad(sig, stiffness, damping)
    if contact == "spring":
        return SpringContact(sig, stiffness, damping)
    if contact == "rig":
        return RamLoad(sig)
    raise ValueError(f"contact must be one of {CONTACTS}, got {contact!r}")


def rest_penetration(F_c0, stiffness, width):
    """How far the head presses into the smoothed one-sided wire at rest, m (the inverse
    of k smooth_ramp(p, width) = F_c0)."""
    y = F_c0 / stiffness
    return y - width**2 / (4.0 * y)


def _set(model: Pantograph, key: str, value) -> Pantograph:
    if key == "environment.g":
        return eqx.tree_at(lambda m: m.g, model, jnp.asarray(value, dtype=jnp.float64))
    return eqx.tree_at(leaf_getter(key), model, jnp.asarray(value, dtype=jnp.float64))


def get_value(model: Pantograph, key: str):
    if key == "environment.g":
        return model.g
    return leaf_getter(key)(model)


# --------------------------------------------------------------------------------------
# One study point, chunks of points


@dataclasses.dataclass(frozen=True)
class _Spec:
    """The static part of a study (hashable: part of the jit cache key)."""

    keys: tuple[str, ...]
    contact: str
    suspension: str
    hold_uplift: float | None
    options: SolverOptions
    keep: tuple[str, ...]
    batch: str = "vmap"


def _point_setup(model, spec: _Spec, pv, height, stiffness, damping):
    """Apply a point's parameter values; returns (model, height, stiffness, damping)."""
    for i, key in enumerate(spec.keys):
        if key == "wire.stiffness":
            stiffness = pv[i]
        elif key == "wire.damping":
            damping = pv[i]
        elif key == "operating.height":
            height = pv[i]
        else:
            model = _set(model, key, pv[i])
    if spec.hold_uplift is not None:
        model = calibrate_preten(model, height, spec.hold_uplift)
    return model, height, stiffness, damping


def _effects(spec: _Spec, height, effects):
    if spec.suspension == "linear":
        return (LinearSuspension(height), *effects)
    return tuple(effects)


def _solve(field, y0, ts, options: SolverOptions):
    solver, ctrl, adjoint = options.build()
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(field),
        solver,
        ts[0],
        ts[-1],
        options.dt0,
        y0,
        saveat=diffrax.SaveAt(ts=ts),
        stepsize_controller=ctrl,
        max_steps=options.max_steps,
        adjoint=adjoint,
        throw=False,
    )
    return sol.ys, sol.result._value, sol.stats["num_steps"]


def _point(model, effects, spec: _Spec, pv, f, a, height, stiffness, damping, ts, settle):
    model, height, stiffness, damping = _point_setup(model, spec, pv, height, stiffness, damping)
    load = make_load(spec.contact, f, a, stiffness, damping)
    field = make_field(model, load, height, _effects(spec, height, effects))
    ys, result, steps = _solve(field, field.rest_state(), ts, spec.options)
    ch = observe(field, ts, ys)
    mask = ts >= settle
    p0 = None
    if spec.contact == "wire":
        p0 = rest_penetration(field.eq.F_c, stiffness, model.smoothing.contact)
    ok = (result == 0) & jnp.all(jnp.isfinite(ys["x"]))
    out = {
        k: jnp.where(ok, v, jnp.nan) for k, v in sharp_metrics(ch, mask, spec.contact, p0).items()
    }
    out["ok"] = ok
    out["num_steps"] = steps
    out["static_contact_force_N"] = field.eq.F_c
    traces = {k: ch[k] for k in spec.keep if k != "separation_m"}
    if "separation_m" in spec.keep:
        traces["separation_m"] = (
            ch["ram_m"] - ch["head_m"] - p0
            if spec.contact == "wire"
            else jnp.full_like(ts, jnp.nan)
        )
    return out, traces


def sharp_metrics(ch: Mapping[str, Array], mask: Array, contact: str, p0=None) -> dict:
    """The study metrics (module docstring) from one run's channels, on `mask`."""
    n = jnp.maximum(jnp.sum(mask), 1)

    def mean(x):
        return jnp.sum(jnp.where(mask, x, 0.0)) / n

    def mx(x):
        return jnp.max(jnp.where(mask, x, -jnp.inf))

    Fc = ch["contact_force_N"]
    Fc_mean = mean(Fc)
    if contact == "wire":
        sep = ch["ram_m"] - ch["head_m"] - p0
        lost = sep > 0.0
        sep_max = jnp.maximum(mx(sep), 0.0)
    else:
        lost = Fc < 0.0
        sep_max = jnp.asarray(jnp.nan)
    return {
        "loss_of_contact_fraction": mean(lost.astype(jnp.float64)),
        "contact_force_peak_N": mx(Fc),
        "contact_force_std_N": jnp.sqrt(mean((Fc - Fc_mean) ** 2)),
        "contact_force_mean_N": Fc_mean,
        "contact_force_min_N": -mx(-Fc),
        "separation_max_m": sep_max,
        "frame_peak_m": mx(jnp.abs(ch["frame_m"])),
        "head_rel_peak_m": mx(jnp.abs(ch["head_rel_m"])),
        "suspension_force_peak_N": mx(ch["suspension_force_N"]),
    }


def _chunk(model, effects, spec, pv, f, a, height, stiffness, damping, ts, settle):
    TRACE_COUNT["chunk"] += 1

    def one(p, fi, ai):
        return _point(model, effects, spec, p, fi, ai, height, stiffness, damping, ts, settle)

    if spec.batch == "map":
        return jax.lax.map(lambda x: one(*x), (pv, f, a))
    return jax.vmap(one)(pv, f, a)


_chunk_jit = eqx.filter_jit(_chunk)


# --------------------------------------------------------------------------------------
# Results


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
        with open(path, "w") as fh:
            json.dump(self.to_json(), fh, indent=1, allow_nan=False)
            fh.write("\n")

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


# --------------------------------------------------------------------------------------
# The entry functions


def grid_points(params: Mapping[str, Sequence[float]] | None = None) -> dict[str, np.ndarray]:
    """The outer product of per-key values, as parameter sets (key -> array of sets)."""
    params = dict(params or {})
    if not params:
        return {}
    mesh = np.meshgrid(*[np.asarray(v, dtype=float) for v in params.values()], indexing="ij")
    return {k: m.ravel() for k, m in zip(params, mesh)}


def run_points(
    model: Pantograph,
    *,
    height: float,
    frequencies,
    amplitudes,
    param_sets: Mapping[str, Sequence[float]] | None = None,
    duration: float = 5.0,
    settle: float = 1.0,
    sample_rate: float = 500.0,
    contact: str = "wire",
    stiffness: float = WIRE_STIFFNESS,
    damping: float = WIRE_DAMPING,
    suspension: str = "stops",
    hold_uplift: float | None = None,
    effects: tuple[Effect, ...] = (),
    chunk_size: int = 32,
    options: SolverOptions = SolverOptions(),
    keep: Sequence[str] = (),
    batch: str = "vmap",
    progress: Callable[[int, int], None] | None = None,
) -> StudyResult:
    """Solve a list of study points, chunked and vmapped.

    Point i is (the i-th value of every `param_sets` key, frequencies[i], amplitudes[i]);
    scalars broadcast. `run_study` builds the usual outer product on top of this.

    Arguments:
        model: the pantograph.
        height: static operating control-bar height, m.
        frequencies: excitation frequency of each point, Hz.
        amplitudes: excitation amplitude (wire or ram displacement) of each point, m.
        param_sets: key -> value of each point; keys as in `study_keys()`.
        duration: seconds simulated from rest; metrics use t >= settle.
        sample_rate: samples per second of the saved (metric) grid.
        contact: "wire" (one-sided WireLoad on m_h), "spring" (two-sided, on m_h), "rig"
            (RamLoad: the test rig's K_f on the reduced mass m_red).
        stiffness, damping: the wire or spring contact, N/m and N s/m.
        suspension: "stops" (the stop law 3.1) or "linear" (`LinearSuspension`).
        hold_uplift: if given, PRETEN is re-solved at every point so the static uplift at
            the height stays at this value, N (as the experimenters set the spring).
        effects: extra model augmentations.
        chunk_size: points per compiled vmapped solve.
        options: solver settings.
        keep: channels to return as traces (of `TRACE_CHANNELS`, or "separation_m").
        batch: how a chunk runs its points inside its one compiled call: "vmap" (in
            lockstep, what accelerators want) or "map" (`jax.lax.map`, one after another:
            on a CPU no lane waits for the slowest; docs/studies.md compares them).
        progress: called as progress(chunks done, chunks) after each chunk.

    Returns:
        A `StudyResult` in the order of the points. Metrics of a point whose solve failed
        are NaN and its `ok` is False.
    """
    if contact not in CONTACTS:
        raise ValueError(f"contact must be one of {CONTACTS}, got {contact!r}")
    if suspension not in SUSPENSIONS:
        raise ValueError(f"suspension must be one of {SUSPENSIONS}, got {suspension!r}")
    if not duration > 0:
        raise ValueError(f"duration must be > 0, got {duration!r}")
    if not 0 <= settle < duration:
        raise ValueError(f"settle must lie in [0, duration), got {settle!r}")
    if not sample_rate > 0:
        raise ValueError(f"sample_rate must be > 0, got {sample_rate!r}")
    if not (isinstance(chunk_size, int) and chunk_size >= 1):
        raise ValueError(f"chunk_size must be a positive integer, got {chunk_size!r}")
    if batch not in ("vmap", "map"):
        raise ValueError(f"batch must be 'vmap' or 'map', got {batch!r}")
    for k in keep:
        if k not in (*TRACE_CHANNELS, "separation_m"):
            raise ValueError(f"keep: unknown channel {k!r}")
    param_sets = dict(param_sets or {})
    check_keys(list(param_sets))
    keys = tuple(param_sets)
    arrays = [
        np.atleast_1d(np.asarray(v, dtype=float))
        for v in (frequencies, amplitudes, *param_sets.values())
    ]
    try:
        arrays = np.broadcast_arrays(*arrays)
    except ValueError:
        raise ValueError("frequencies, amplitudes and param_sets must have one length") from None
    F, A, *cols = arrays
    if F.ndim != 1:
        raise ValueError("frequencies, amplitudes and param_sets must be 1-D")
    for name, arr in (("frequencies", F), ("amplitudes", A)):
        if not np.all(np.isfinite(arr)) or np.any(arr < 0):
            raise ValueError(f"{name} must be finite and >= 0")
    P = np.stack(cols, axis=-1) if keys else np.zeros((F.size, 0))
    n = F.size
    # Solve like with like: a vmapped solve steps until its slowest member is done, so the
    # points are chunked in order of frequency and amplitude, then put back.
    order = np.lexsort((A, F))
    n_chunks = -(-n // chunk_size)
    idx = np.concatenate([order, np.repeat(order[-1:], n_chunks * chunk_size - n)])
    ts = jnp.asarray(np.arange(int(round(duration * sample_rate)) + 1) / sample_rate)
    spec = _Spec(keys, contact, suspension, hold_uplift, options, tuple(keep), batch)
    args = (
        jnp.asarray(height, dtype=jnp.float64),
        jnp.asarray(float(stiffness)),
        jnp.asarray(float(damping)),
    )
    t0 = time.perf_counter()
    outs, trs = [], []
    for c in range(n_chunks):
        sl = idx[c * chunk_size : (c + 1) * chunk_size]
        m, tr = _chunk_jit(
            model,
            tuple(effects),
            spec,
            jnp.asarray(P[sl]),
            jnp.asarray(F[sl]),
            jnp.asarray(A[sl]),
            *args,
            ts,
            jnp.asarray(float(settle)),
        )
        outs.append(jax.tree_util.tree_map(np.asarray, m))
        trs.append(jax.tree_util.tree_map(np.asarray, tr))
        if progress is not None:
            progress(c + 1, n_chunks)
    elapsed = time.perf_counter() - t0
    inv = np.empty(n, dtype=int)
    inv[order] = np.arange(n)

    def gather(parts):
        return np.concatenate(parts)[:n][inv]

    columns: dict[str, np.ndarray] = {k: P[:, i] for i, k in enumerate(keys)}
    columns["frequency_hz"] = F
    columns["amplitude_m"] = A
    for name in (*METRICS, "static_contact_force_N", "ok", "num_steps"):
        columns[name] = gather([o[name] for o in outs])
    traces = {k: gather([t[k] for t in trs]) for k in trs[0]} if keep else None
    settings = {
        "height_m": float(height),
        "contact": contact,
        "stiffness_N_per_m": float(stiffness) if contact != "rig" else None,
        "damping_Ns_per_m": float(damping) if contact != "rig" else None,
        "suspension": suspension,
        "hold_uplift_N": hold_uplift,
        "duration_s": float(duration),
        "settle_s": float(settle),
        "sample_rate_hz": float(sample_rate),
        "points": int(n),
        "chunk_size": int(chunk_size),
        "chunks": int(n_chunks),
        "batch": batch,
        "solver": dataclasses.asdict(options),
        "effects": [type(e).__name__ for e in effects],
        "elapsed_s": elapsed,
        "all_ok": bool(np.all(columns["ok"])),
    }
    return StudyResult(columns, keys, settings, np.asarray(ts) if keep else None, traces)


def run_study(
    model: Pantograph,
    *,
    frequencies,
    amplitudes,
    param_sets: Mapping[str, Sequence[float]] | None = None,
    **kwargs,
) -> StudyResult:
    """Every (parameter set, frequency, amplitude) combination, chunked and vmapped.

    Arguments:
        param_sets: key -> values, one value per parameter set (all the same length);
            `grid_points` makes an outer product of per-key values.
        frequencies, amplitudes: 1-D lists, Hz and m.
        **kwargs: as for `run_points` (height, duration, settle, contact, ...).

    Returns:
        A `StudyResult`, rows ordered parameter set (slowest), frequency, amplitude.
    """
    param_sets = {
        k: np.atleast_1d(np.asarray(v, dtype=float)) for k, v in (param_sets or {}).items()
    }
    check_keys(list(param_sets))
    lens = {len(v) for v in param_sets.values()}
    if len(lens) > 1:
        raise ValueError(f"param_sets: every key needs the same number of values, got {lens}")
    n_sets = lens.pop() if lens else 1
    freqs = np.atleast_1d(np.asarray(frequencies, dtype=float))
    amps = np.atleast_1d(np.asarray(amplitudes, dtype=float))
    for name, arr in (("frequencies", freqs), ("amplitudes", amps)):
        if arr.ndim != 1 or arr.size == 0:
            raise ValueError(f"{name} must be a non-empty 1-D list")
    S, F, A = (x.ravel() for x in np.meshgrid(np.arange(n_sets), freqs, amps, indexing="ij"))
    return run_points(
        model,
        frequencies=F,
        amplitudes=A,
        param_sets={k: v[S] for k, v in param_sets.items()},
        **kwargs,
    )


def run_grid(
    model: Pantograph,
    *,
    params: Mapping[str, Sequence[float]] | None = None,
    frequencies,
    amplitudes,
    **kwargs,
) -> StudyResult:
    """`run_study` over the outer product of `params` (key -> values) x frequencies x
    amplitudes."""
    return run_study(
        model,
        param_sets=grid_points(params),
        frequencies=frequencies,
        amplitudes=amplitudes,
        **kwargs,
    )


# --------------------------------------------------------------------------------------
# The linear 2-mass model, driven by the same load


class LinearField(eqx.Module):
    """The 2-mass model (2.5)-(2.6) as a vector field, coupled to any `Load`: state
    (y_F, y_F', y_H, y_H'), displacements from rest; the load's F_c acts on the head."""

    lin: eqx.Module
    load: Load
    model: Pantograph
    F_c0: Array

    def contact(self, t, y):
        return self.load.contact_force(t, y[2], y[3], self.F_c0, self.model)

    def __call__(self, t, y, args):
        L = self.lin
        yF, vF, yH, vH = y[0], y[1], y[2], y[3]
        head = L.K_H * (yH - yF) + L.B_H * (vH - vF)
        aF = (-L.K_F * yF - L.B_F * vF + head) / L.M_F
        aH = (-head - (self.contact(t, y) - self.F_c0)) / L.M_H
        return jnp.stack([vF, aF, vH, aH])


def _linear_point(model, contact, f, a, height, stiffness, damping, ts, options, head):
    TRACE_COUNT["linear"] += 1
    load = make_load(contact, f, a, stiffness, damping)
    mh = load.head_mass(model)
    lin = linearise(model, height, head=head, head_mass=mh)
    F_c0 = uplift(model, height, head_mass=mh)
    field = LinearField(lin, load, model, F_c0)
    ys, result, _ = _solve(field, jnp.zeros(4), ts, options)
    Fc = jax.vmap(field.contact)(ts, ys)
    w = jax.vmap(lambda t: load.input(t)[0])(ts)
    Fh = jax.vmap(
        lambda y: (
            static_suspension_force(model, height)
            - lin.K_H * (y[2] - y[0])
            - lin.B_H * (y[3] - y[1])
        )
    )(ys)
    ch = {
        "ram_m": w,
        "head_m": ys[:, 2],
        "frame_m": ys[:, 0],
        "head_rel_m": ys[:, 2] - ys[:, 0],
        "contact_force_N": Fc,
        "suspension_force_N": Fh,
    }
    if contact == "wire":
        ch["separation_m"] = (
            w - ys[:, 2] - rest_penetration(F_c0, stiffness, model.smoothing.contact)
        )
    return ch, result


_linear_jit = eqx.filter_jit(
    eqx.filter_vmap(_linear_point, in_axes=(None, None, 0, 0, None, None, None, None, None, None))
)


def linear_runs(
    model: Pantograph,
    *,
    height: float,
    frequencies,
    amplitudes,
    duration: float,
    sample_rate: float = 500.0,
    contact: str = "spring",
    stiffness: float = WIRE_STIFFNESS,
    damping: float = WIRE_DAMPING,
    head: str = "nominal",
    options: SolverOptions = SolverOptions(),
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """The linearised 2-mass model (`linearise`, Table 2.1) at `height`, driven by the same
    load as the nonlinear runs, for each (frequency, amplitude) pair (broadcast); integrated
    with diffrax. With `contact="spring"` the whole system is linear (checked in the tests
    against `frequency_response`).

    Returns:
        (ts, channels): channel -> (runs, len(ts)), the names of `TRACE_CHANNELS`.
    """
    f, a = np.broadcast_arrays(
        np.atleast_1d(np.asarray(frequencies, dtype=float)),
        np.atleast_1d(np.asarray(amplitudes, dtype=float)),
    )
    ts = jnp.asarray(np.arange(int(round(duration * sample_rate)) + 1) / sample_rate)
    ch, res = _linear_jit(
        model,
        contact,
        jnp.asarray(f),
        jnp.asarray(a),
        jnp.asarray(float(height)),
        jnp.asarray(float(stiffness)),
        jnp.asarray(float(damping)),
        ts,
        options,
        head,
    )
    if np.any(np.asarray(res) != 0):
        raise RuntimeError("a linear-model solve did not finish")
    return np.asarray(ts), {k: np.asarray(v) for k, v in ch.items()}


def nrms(test, reference, mask=None) -> float:
    """Normalised RMS difference: RMS(test - reference) / RMS(reference - mean), on mask."""
    test, reference = np.asarray(test), np.asarray(reference)
    if mask is not None:
        test, reference = test[..., mask], reference[..., mask]
    den = np.sqrt(np.mean((reference - reference.mean(-1, keepdims=True)) ** 2, -1))
    return np.sqrt(np.mean((test - reference) ** 2, -1)) / den


# --------------------------------------------------------------------------------------
# Gradient sensitivities

SENSITIVITY_METRICS = (
    "contact_force_rms_N",
    "loss_of_contact_smooth",
    "frame_peak_smooth_m",
    "suspension_force_peak_smooth_N",
)
SENSITIVITY_CONTACTS = ("spring", "rig", "wire")


def physical_keys() -> list[str]:
    """Every physical parameter of the frame, head and rig, as config keys (smoothing
    widths and g left out)."""
    names = config_value_names()
    return [f"{sec}.{k}" for sec in ("frame", "head", "rig") for k in names[sec]]


def smooth_metrics(ch, mask, contact: str, *, force_width, p: int) -> dict:
    """Differentiable versions of the study metrics, on `mask`.

    contact_force_rms_N: RMS of F_c about its mean. loss_of_contact_smooth: the mean of
    smooth_step(-F_c, force_width), the time fraction with F_c < 0 (the contact would
    have let go); for the one-sided wire, whose F_c never goes below zero, it is
    2 smooth_step(-F_c, force_width) = 1 - F_c / sqrt(F_c^2 + width^2), 1 without contact.
    frame_peak_smooth_m, suspension_force_peak_smooth_N: p-means (mean |x|^p)^(1/p), a
    smooth stand-in for the peak (below it by a factor that depends on the waveform, not
    on the parameters to first order, so elasticities compare with those of the peak).
    """
    w = mask.astype(jnp.float64)
    n = jnp.sum(w)

    def mean(x):
        return jnp.sum(w * x) / n

    def pmean(x):
        scale = jax.lax.stop_gradient(jnp.max(jnp.where(mask, jnp.abs(x), 0.0))) + 1e-300
        return scale * mean((x / scale) ** p) ** (1.0 / p)

    Fc = ch["contact_force_N"]
    dF = Fc - mean(Fc)
    step = smooth_step(-Fc, force_width)
    lost = 2.0 * step if contact == "wire" else step
    return {
        "contact_force_rms_N": jnp.sqrt(mean(dF**2)),
        "loss_of_contact_smooth": mean(lost),
        "frame_peak_smooth_m": pmean(ch["frame_m"]),
        "suspension_force_peak_smooth_N": pmean(ch["suspension_force_N"]),
    }


@dataclasses.dataclass
class SensitivityResult:
    """Elasticities d ln(metric) / d ln(parameter) over a frequency sweep.

    Attributes:
        keys: the parameters (config keys).
        values: their nominal values.
        frequencies: Hz.
        metrics: metric name -> (frequencies,) nominal values.
        derivative: metric -> (frequencies, keys) d metric / d parameter (per unit).
        elasticity: metric -> (frequencies, keys); 0 for a parameter whose value is 0
            (its derivative is still in `derivative`), NaN where the metric is 0.
        settings: how it was computed.
    """

    keys: list[str]
    values: np.ndarray
    frequencies: np.ndarray
    metrics: dict[str, np.ndarray]
    derivative: dict[str, np.ndarray]
    elasticity: dict[str, np.ndarray]
    settings: dict

    def ranking(self, metric: str, floor: float = 0.01) -> list[dict]:
        """Parameters ranked by the RMS over frequency of |elasticity| for `metric`,
        leaving out frequencies where the metric is below `floor` times its largest value
        over the sweep (an elasticity of a near-zero metric is large and says little)."""
        E = self.elasticity[metric].copy()
        M = np.abs(self.metrics[metric])
        if np.any(np.isfinite(M)):
            E[M < floor * np.nanmax(M)] = np.nan
        valid = np.isfinite(E)
        count = valid.sum(axis=0)
        sq = np.where(valid, E, 0.0) ** 2
        # NaN where no frequency is left (a metric that is zero over the whole sweep)
        score = np.where(count > 0, np.sqrt(sq.sum(axis=0) / np.maximum(count, 1)), np.nan)
        peak_i = np.nanargmax(np.abs(np.where(np.isnan(E), 0.0, E)), axis=0)
        order = np.argsort(-np.nan_to_num(score, nan=-1.0), kind="stable")
        return [
            {
                "parameter": self.keys[j],
                "value": float(self.values[j]),
                "rms_elasticity": _py(score[j]),
                "largest_elasticity": _py(E[peak_i[j], j]),
                "at_frequency_hz": float(self.frequencies[peak_i[j]]),
            }
            for j in order
        ]

    def rows(self) -> list[dict]:
        out = []
        for i, f in enumerate(self.frequencies):
            for j, k in enumerate(self.keys):
                row = {"frequency_hz": float(f), "parameter": k, "value": float(self.values[j])}
                for m in self.metrics:
                    row[m] = _py(self.metrics[m][i])
                    row[f"elasticity_{m}"] = _py(self.elasticity[m][i, j])
                    row[f"derivative_{m}"] = _py(self.derivative[m][i, j])
                out.append(row)
        return out

    def to_json(self) -> dict:
        return {
            "settings": _jsonable(self.settings),
            "parameters": [{"key": k, "value": float(v)} for k, v in zip(self.keys, self.values)],
            "frequencies_hz": self.frequencies.tolist(),
            "metrics": {m: _jsonable(v) for m, v in self.metrics.items()},
            "elasticity": {m: _jsonable(v) for m, v in self.elasticity.items()},
            "ranking": {m: self.ranking(m) for m in self.metrics},
        }


def _sens_point(
    model,
    keys,
    scales,
    s,
    f,
    a,
    height,
    stiffness,
    damping,
    ts,
    settle,
    contact,
    options,
    force_width,
    p,
    hold,
):
    for k, sc, si in zip(keys, scales, s):
        model = _set(model, k, get_value(model, k) + sc * si)
    if hold is not None:
        model = calibrate_preten(model, height, hold)
    load = make_load(contact, f, a, stiffness, damping)
    field = make_field(model, load, height)
    ys, result, _ = _solve(field, field.rest_state(), ts, options)
    ch = observe(field, ts, ys)
    met = smooth_metrics(ch, ts >= settle, contact, force_width=force_width, p=p)
    vec = jnp.stack([met[m] for m in SENSITIVITY_METRICS])
    return vec, (vec, result)


def _sens_freq(
    model,
    keys,
    scales,
    f,
    a,
    height,
    stiffness,
    damping,
    ts,
    settle,
    contact,
    options,
    force_width,
    p,
    hold,
):
    TRACE_COUNT["sensitivity"] += 1

    def g(s):
        return _sens_point(
            model,
            keys,
            scales,
            s,
            f,
            a,
            height,
            stiffness,
            damping,
            ts,
            settle,
            contact,
            options,
            force_width,
            p,
            hold,
        )

    jac, (vals, result) = jax.jacfwd(g, has_aux=True)(jnp.zeros(len(keys)))
    return jac, vals, result


_sens_jit = eqx.filter_jit(
    eqx.filter_vmap(_sens_freq, in_axes=(None, None, None, 0) + (None,) * 11)
)


def sensitivities(
    model: Pantograph,
    *,
    height: float,
    frequencies,
    amplitude: float = 0.01,
    keys: Sequence[str] | None = None,
    duration: float = 4.0,
    settle: float = 2.0,
    sample_rate: float = 500.0,
    contact: str = "spring",
    stiffness: float = WIRE_STIFFNESS,
    damping: float = WIRE_DAMPING,
    force_width: float = 5.0,
    p: int = 16,
    hold_uplift: float | None = None,
    chunk_size: int = 8,
    options: SolverOptions = SolverOptions(adjoint="forward"),
) -> SensitivityResult:
    """Elasticities of the `SENSITIVITY_METRICS` with respect to every physical parameter,
    by forward-mode differentiation (jax.jacfwd) through the diffrax solve, vmapped over
    the frequency sweep (in chunks of `chunk_size` frequencies).

    Each parameter is perturbed as p = p0 + |p0| s (or p0 + s when p0 = 0), so the
    derivative in s at 0, divided by the metric, is the elasticity d ln M / d ln p.
    The static rest (equilibrium) moves with the parameters; PRETEN is not recalibrated.

    Arguments:
        contact: "spring" (two-sided wire spring on m_h, the default: F_c < 0 marks where
            a wire would let go, and the response is smooth in the parameters), "rig"
            (the test rig, where K_f, c_f, m_red act) or "wire" (one-sided; its
            loss-of-contact bouncing is chaotic, so derivatives over long runs are not
            meaningful).
        force_width: the smooth step's width for the loss-of-contact fraction, N.
        hold_uplift: if given, PRETEN is re-solved after each perturbation so the static
            uplift stays at this value (N): the sensitivities then show the dynamics alone,
            not the shift of the uplift (and PRETEN's own elasticity is 0).
        p: the p-mean exponent (even) standing in for peaks.
        options: solver settings; adjoint "forward" is what jacfwd needs.

    Returns:
        A `SensitivityResult`.
    """
    if contact not in SENSITIVITY_CONTACTS:
        raise ValueError(f"contact must be one of {SENSITIVITY_CONTACTS}, got {contact!r}")
    if p % 2 or p < 2:
        raise ValueError(f"p must be an even integer >= 2, got {p!r}")
    if not 0 <= settle < duration:
        raise ValueError(f"settle must lie in [0, duration), got {settle!r}")
    keys = list(physical_keys() if keys is None else keys)
    check_keys(keys, where="keys")
    values = np.array([float(get_value(model, k)) for k in keys])
    scales = jnp.asarray(np.where(values != 0.0, np.abs(values), 1.0))
    freqs = np.atleast_1d(np.asarray(frequencies, dtype=float))
    ts = jnp.asarray(np.arange(int(round(duration * sample_rate)) + 1) / sample_rate)
    n = freqs.size
    n_chunks = -(-n // chunk_size)
    padded = np.concatenate([freqs, np.repeat(freqs[-1:], n_chunks * chunk_size - n)])
    t0 = time.perf_counter()
    jacs, vals, res = [], [], []
    for c in range(n_chunks):
        fc = jnp.asarray(padded[c * chunk_size : (c + 1) * chunk_size])
        j, v, r = _sens_jit(
            model,
            tuple(keys),
            scales,
            fc,
            jnp.asarray(float(amplitude)),
            jnp.asarray(float(height)),
            jnp.asarray(float(stiffness)),
            jnp.asarray(float(damping)),
            ts,
            jnp.asarray(float(settle)),
            contact,
            options,
            float(force_width),
            int(p),
            hold_uplift,
        )
        jacs.append(np.asarray(j))
        vals.append(np.asarray(v))
        res.append(np.asarray(r))
    jac = np.concatenate(jacs)[:n]  # (F, M, P): d metric / d s
    val = np.concatenate(vals)[:n]  # (F, M)
    result = np.concatenate(res)[:n]
    if np.any(result != 0):
        bad = freqs[result != 0]
        raise RuntimeError(f"sensitivity solves did not finish at {bad.tolist()} Hz")
    sc = np.asarray(scales)
    sign = np.where(values != 0.0, np.sign(values), 0.0)
    metrics, deriv, elast = {}, {}, {}
    for i, m in enumerate(SENSITIVITY_METRICS):
        metrics[m] = val[:, i]
        deriv[m] = jac[:, i, :] / sc
        with np.errstate(divide="ignore", invalid="ignore"):
            e = jac[:, i, :] * sign / val[:, i : i + 1]
        e[np.abs(val[:, i]) < 1e-12] = np.nan
        elast[m] = e
    settings = {
        "height_m": float(height),
        "amplitude_m": float(amplitude),
        "contact": contact,
        "stiffness_N_per_m": float(stiffness) if contact != "rig" else None,
        "damping_Ns_per_m": float(damping) if contact != "rig" else None,
        "duration_s": float(duration),
        "settle_s": float(settle),
        "sample_rate_hz": float(sample_rate),
        "force_width_N": float(force_width),
        "p": int(p),
        "hold_uplift_N": hold_uplift,
        "solver": dataclasses.asdict(options),
        "elapsed_s": time.perf_counter() - t0,
        "note": "elasticity = d ln metric / d ln parameter (0 for a parameter equal to 0)",
    }
    return SensitivityResult(keys, values, freqs, metrics, deriv, elast, settings)


# --------------------------------------------------------------------------------------
# Chapter 2 reproduced (Figs. 2.10-2.23)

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


# --------------------------------------------------------------------------------------
# Figures (matplotlib, imported only when a figure is asked for)


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


_STYLE = {"input": dict(color="0.4", ls=":", lw=1.2)}
_LINES = ("-", "--", "-.", (0, (5, 1, 1, 1, 1, 1)))


def _save(fig, path, dpi=80):
    fig.tight_layout()
    with atomic_target(path) as tmp:
        fig.savefig(tmp, dpi=dpi)
    _plt().close(fig)


def plot_chapter2(res: Chapter2Result, folder, *, show_s: float = 4.0) -> list[str]:
    """Write the Chapter 2 figures (PNG) into `folder`; returns their file names."""
    import os

    plt = _plt()
    written = []

    def name(n):
        written.append(n)
        return os.path.join(folder, n)

    # Figs. 2.10-2.15: head trajectories, nonlinear against linear
    mc = res.traces["model_comparison"]
    ts, cur = mc["ts"], mc["curves"]
    sel = ts <= res.settings["window"]
    fig, axes = plt.subplots(3, 2, figsize=(10, 8.5))
    for ax, (case, c) in zip(axes.T.ravel(), cur.items()):
        ax.plot(ts[sel], 100 * c["linear"]["ram_m"][sel], label="wire input", **_STYLE["input"])
        ax.plot(ts[sel], 100 * c["linear"]["head_m"][sel], "-", lw=1.2, label="linear 2-mass model")
        ax.plot(
            ts[sel],
            100 * c["geometry"]["head_m"][sel],
            "--",
            lw=1.2,
            label="nonlinear, geometry only",
        )
        ax.plot(
            ts[sel],
            100 * c["full"]["head_m"][sel],
            "-.",
            lw=1.0,
            label="nonlinear, stops + friction",
        )
        ax.set_title(case, fontsize=10)
        ax.set_ylabel("head displacement (cm)")
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("time (s)")
    axes[-1, 1].set_xlabel("time (s)")
    axes[0, 0].legend(fontsize=7, loc="lower left")
    fig.suptitle("Figs. 2.10-2.15: nonlinear against linear model (head trajectory)")
    _save(fig, name("fig2_10-15_model_comparison.png"))

    # the adequacy threshold
    sw = res.tables["adequacy_sweep"]
    a = np.array([r["amplitude_m"] for r in sw]) * 100
    fig, ax = plt.subplots(figsize=(6.5, 4))
    for col, lab, ls in (
        ("nrms_head_geometry_window", f"geometry only, first {res.settings['window']:g} s", "-"),
        ("nrms_head_full_window", f"stops + friction, first {res.settings['window']:g} s", "--"),
        ("nrms_head_geometry_late", "geometry only, 1-10 s", ":"),
    ):
        ax.plot(a, [r[col] for r in sw], ls, marker="o", ms=3, label=lab)
    ax.axhline(ADEQUATE_NRMS, color="k", lw=0.8)
    ax.set_yscale("log")
    ax.set_xlabel("wire amplitude at 1 Hz (cm)")
    ax.set_ylabel("NRMS head difference, nonlinear vs linear")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, which="both")
    ax.set_title("Where the linear model stops being adequate", fontsize=10)
    _save(fig, name("linear_adequacy.png"))

    def pair(key, title, fname, labels=None):
        tr = res.traces[key]
        ts, cur = tr["ts"], tr["curves"]
        sel = ts <= show_s
        fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 6.5), sharex=True)
        first = next(iter(cur.values()))
        a1.plot(
            ts[sel], 100 * first["ram_m"][sel], label="wire input (displacement)", **_STYLE["input"]
        )
        for (lab, c), ls in zip(cur.items(), _LINES):
            a1.plot(ts[sel], 100 * c["head_m"][sel], ls=ls, lw=1.1, label=lab)
            a2.plot(ts[sel], c["contact_force_N"][sel], ls=ls, lw=1.0, label=lab)
        a1.set_ylabel("head displacement (cm)")
        a2.set_ylabel("contact force (N)")
        a2.set_xlabel("time (s)")
        a1.legend(fontsize=8, loc="lower left")
        for ax in (a1, a2):
            ax.grid(alpha=0.3)
        a1.set_title(title, fontsize=10)
        _save(fig, name(fname))

    pair(
        "stops",
        "Figs. 2.16-2.17: head suspension with stops against a linear one (1 Hz, 10 cm)",
        "fig2_16-17_stops.png",
    )
    pair(
        "head_friction",
        "Figs. 2.18-2.19: head-suspension Coulomb friction (linear suspension)",
        "fig2_18-19_head_friction.png",
    )
    pair(
        "base_friction",
        "Figs. 2.20-2.21: base-pivot Coulomb friction (linear suspension)",
        "fig2_20-21_base_friction.png",
    )
    pair(
        "baseline",
        "Figs. 2.22-2.23: all baseline nonlinearities (stops, 10 N, 1 Nm)",
        "fig2_22-23_baseline.png",
    )
    return written


def plot_sensitivity(res: SensitivityResult, path, *, top: int = 12) -> None:
    """Heat maps of the elasticities (parameters by frequency), one panel per metric,
    parameters ordered by their ranking for each metric."""
    plt = _plt()
    fig, axes = plt.subplots(2, 2, figsize=(12, 9))
    for ax, m in zip(axes.ravel(), res.metrics):
        rank = [r["parameter"] for r in res.ranking(m)][:top]
        idx = [res.keys.index(k) for k in rank]
        E = res.elasticity[m][:, idx].T
        lim = np.nanmax(np.abs(E)) if np.any(np.isfinite(E)) else 1.0
        im = ax.imshow(
            E,
            aspect="auto",
            cmap="RdBu_r",
            vmin=-lim,
            vmax=lim,
            extent=(-0.5, len(res.frequencies) - 0.5, len(idx) - 0.5, -0.5),
        )
        ax.set_yticks(range(len(idx)), rank, fontsize=7)
        step = max(1, len(res.frequencies) // 9)
        ticks = list(range(0, len(res.frequencies), step))
        ax.set_xticks(ticks, [f"{res.frequencies[i]:g}" for i in ticks], fontsize=7)
        ax.set_xlabel("frequency (Hz)", fontsize=8)
        ax.set_title(f"d ln({m}) / d ln(p)", fontsize=9)
        fig.colorbar(im, ax=ax, shrink=0.8)
    _save(fig, path)


def plot_grid(
    res: StudyResult,
    path,
    *,
    metrics=(
        "loss_of_contact_fraction",
        "contact_force_peak_N",
        "contact_force_std_N",
        "separation_max_m",
        "frame_peak_m",
        "suspension_force_peak_N",
    ),
) -> None:
    """Each metric against frequency, one line per parameter set and amplitude."""
    plt = _plt()
    fig, axes = plt.subplots(2, 3, figsize=(13, 7))
    cols = res.columns
    groups: dict[tuple, list[int]] = {}
    for i in range(len(res)):
        key = tuple(float(cols[k][i]) for k in res.param_keys) + (float(cols["amplitude_m"][i]),)
        groups.setdefault(key, []).append(i)
    for ax, m in zip(axes.ravel(), metrics):
        for key, idx in list(groups.items())[:12]:
            idx = sorted(idx, key=lambda i: cols["frequency_hz"][i])
            lab = (
                ", ".join(f"{k}={v:g}" for k, v in zip(res.param_keys, key))
                + f", {key[-1] * 100:g} cm"
            )
            ax.plot(cols["frequency_hz"][idx], cols[m][idx], marker="o", ms=3, label=lab)
        ax.set_title(m, fontsize=9)
        ax.set_xlabel("frequency (Hz)", fontsize=8)
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=6)
    _save(fig, path)


# --------------------------------------------------------------------------------------
# Scale: many parameter sets x a frequency sweep in one chunked call

SCALE_KEYS = (
    "head.K_h",
    "head.B_h",
    "head.B_hc",
    "head.BRKWY",
    "head.m_h",
    "frame.B_b",
    "frame.B_bc",
)
SCALE_FREQUENCIES = tuple(1.0 + 0.5 * i for i in range(17))  # 1 ... 9 Hz


def random_parameter_sets(
    model: Pantograph,
    n: int,
    *,
    keys: Sequence[str] = SCALE_KEYS,
    spread: float = 0.2,
    seed: int = 0,
) -> dict[str, np.ndarray]:
    """`n` parameter sets, each key log-uniform within a factor (1 +- spread) of nominal."""
    if not (isinstance(n, int) and n >= 1):
        raise ValueError(f"n must be a positive integer, got {n!r}")
    if not 0 <= spread < 1:
        raise ValueError(f"spread must lie in [0, 1), got {spread!r}")
    check_keys(list(keys), where="keys")
    rng = np.random.default_rng(seed)
    lo, hi = np.log1p(-spread), np.log1p(spread)
    return {k: float(get_value(model, k)) * np.exp(rng.uniform(lo, hi, n)) for k in keys}


def cpu_seconds() -> float:
    """User plus system CPU time of this process so far, s (resource.getrusage)."""
    import resource

    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def peak_rss_mb() -> float:
    """The process's peak resident memory so far, MB (resource.getrusage)."""
    import resource
    import sys

    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return rss / (1024.0**2 if sys.platform == "darwin" else 1024.0)


def scale_study(
    model: Pantograph,
    *,
    height: float,
    n: int = 50,
    frequencies=SCALE_FREQUENCIES,
    amplitude: float = 0.005,
    duration: float = 3.0,
    settle: float = 1.0,
    sample_rate: float = 500.0,
    chunk_size: int = 64,
    spread: float = 0.2,
    seed: int = 0,
    hold_uplift: float | None = None,
    progress: Callable[[int, int], None] | None = None,
    **kwargs,
) -> tuple[StudyResult, dict]:
    """`n` random parameter sets (`random_parameter_sets`) x `frequencies` in one chunked,
    vmapped call, timed, with the process's peak memory.

    Returns:
        (result, resources): resources holds points, elapsed_s (wall clock, compile
        included), cpu_s (this process's user + system CPU time: wall time on a shared
        machine also counts other jobs),
        compile_s (the first chunk's extra time over a later one, estimated), points_per_s,
        rss_before_mb and peak_rss_mb.
    """
    sets = random_parameter_sets(model, n, spread=spread, seed=seed)
    rss0 = peak_rss_mb()
    times = []

    def tick(done, total):
        times.append(time.perf_counter())
        if progress is not None:
            progress(done, total)

    t0, c0 = time.perf_counter(), cpu_seconds()
    res = run_study(
        model,
        height=height,
        param_sets=sets,
        frequencies=frequencies,
        amplitudes=[amplitude],
        duration=duration,
        settle=settle,
        sample_rate=sample_rate,
        chunk_size=chunk_size,
        hold_uplift=hold_uplift,
        progress=tick,
        **kwargs,
    )
    elapsed, cpu = time.perf_counter() - t0, cpu_seconds() - c0
    steps = np.diff([t0, *times])
    compile_s = float(steps[0] - np.median(steps[1:])) if steps.size > 1 else None
    resources = {
        "parameter_sets": int(n),
        "frequencies": int(np.size(frequencies)),
        "points": len(res),
        "chunk_size": int(chunk_size),
        "batch": res.settings["batch"],
        "elapsed_s": elapsed,
        "cpu_s": cpu,
        "compile_s_estimate": compile_s,
        "points_per_s": len(res) / elapsed,
        "rss_before_mb": rss0,
        "peak_rss_mb": peak_rss_mb(),
        "devices": [str(d) for d in jax.devices()],
        "all_ok": bool(np.all(res.columns["ok"])),
    }
    return res, resources
