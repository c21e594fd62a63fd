"""One study point and chunks of points: a chunk is one vmapped, jit-compiled diffrax solve
that returns only the metrics (and, if asked, a few traces).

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
from collections.abc import Mapping

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._custom_types import Array
from .._loads import (
    make_load,
    rest_penetration,
)
from .._rig import make_field
from .._simulate import SolverOptions, observe
from .._static import calibrate_preten
from .._variants import LinearSuspension
from ._varied import set_value

SUSPENSIONS = ("stops", "linear")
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

# The default contact: a stiff "displacement input" wire, 100 kN/m with 700 N s/m (damping
# ratio 0.3 on the head mass, restitution about 0.37). docs/studies.md shows the scan over
# stiffness and damping that chose it: it reproduces the thesis's ~1000 N contact-force
# peaks at 1 Hz, 10 cm and responds regularly, where softer or undamped contacts fling the
# constant-force pantograph off the wire in a chaotic, bistable way.
WIRE_STIFFNESS = 1.0e5
WIRE_DAMPING = 700.0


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
            model = set_value(model, key, pv[i])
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
    # whether the solve finished, by diffrax's own result items
    return sol.ys, sol.result == diffrax.RESULTS.successful, sol.stats["num_steps"]


def _point(model, effects, spec: _Spec, pv, f, a, height, stiffness, damping, ts, settle):
    model, height, stiffness, damping = _point_setup(model, spec, pv, height, stiffness, damping)
    load = make_load(spec.contact, f, a, stiffness, damping)
    field = make_field(model, load, height, _effects(spec, height, effects))
    ys, finished, steps = _solve(field, field.rest_state(), ts, spec.options)
    ch = observe(field, ts, ys)
    mask = ts >= settle
    p0 = None
    if spec.contact == "wire":
        p0 = rest_penetration(field.eq.F_c, stiffness, model.smoothing.contact)
    ok = finished & jnp.all(jnp.isfinite(ys["x"]))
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


@eqx.debug.assert_max_traces(max_traces=None)  # counted: `trace_counts`
def _chunk(model, effects, spec, pv, f, a, height, stiffness, damping, ts, settle):

    def one(p, fi, ai):
        return _point(model, effects, spec, p, fi, ai, height, stiffness, damping, ts, settle)

    if spec.batch == "map":
        return jax.lax.map(lambda x: one(*x), (pv, f, a))
    return jax.vmap(one)(pv, f, a)


_chunk_jit = eqx.filter_jit(_chunk)


def solve_chunk(model, effects, spec: _Spec, P, F, A, shared):
    """One chunk from host values, as one process or a cluster worker runs it: P, F, A the
    chunk's (points, keys) values, frequencies and amplitudes; shared = (height, stiffness,
    damping, ts, settle). Returns (metrics, traces) as numpy arrays."""
    height, stiffness, damping, ts, settle = shared
    m, tr = _chunk_jit(
        model,
        tuple(effects),
        spec,
        jnp.asarray(P),
        jnp.asarray(F),
        jnp.asarray(A),
        jnp.asarray(height, dtype=jnp.float64),
        jnp.asarray(float(stiffness)),
        jnp.asarray(float(damping)),
        jnp.asarray(ts),
        jnp.asarray(float(settle)),
    )
    return jax.tree_util.tree_map(np.asarray, m), jax.tree_util.tree_map(np.asarray, tr)
