"""Integration with diffrax: one run, and sweeps over frequencies, amplitudes and
parameters under one jit (run one after another with lax.map on CPU, vmapped elsewhere).

Solver choice (measured in benchmarks/sweep.py, see benchmarks/README.md): the model is
nonsmooth but not stiff at the thesis's values (fastest rates: stops 2e5 N/m on a few kg,
~30 Hz; smoothed Coulomb friction ~300 1/s), so an explicit 5th-order Runge-Kutta (Tsit5)
under a PID controller beats implicit solvers (Kvaerno5: ~20x slower) and, at equal error,
Dopri5 and Dopri8. rtol 1e-6 / atol 1e-9 keeps the frame error below 0.006 mm over the
first 2 s of every sweep run (fit windows are shorter); over 20 s at resonance it grows to
~0.012 mm, the sensor noise: pass rtol 1e-7 (+35 % time, <= 0.0014 mm) for long runs.
"""

import dataclasses

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._custom_types import Array
from ._geometry import base_spring_stretch
from ._loads import Load, RamLoad, Sine
from ._parallel import can_spread, map_spread
from ._params import Pantograph
from ._rig import Effect, PantographField, make_field

CHANNELS = (
    "ram_m",
    "head_rel_m",
    "frame_m",
    "base_m",
    "accel_m_s2",
    "head_m",
    "contact_force_N",
    "suspension_force_N",
    "contact_lost",
)
DATASET_CHANNELS = ("ram_m", "head_rel_m", "frame_m", "base_m", "accel_m_s2")

# Compilations of the core solve (one per distinct shape / static option set); tests use it.
TRACE_COUNT = {"solve": 0}


class SimulationError(RuntimeError):
    """A solve that did not finish: max_steps reached or a non-finite state."""


@dataclasses.dataclass(frozen=True)
class SolverOptions:
    """Static solver settings (hashable: part of the jit cache key)."""

    solver: str = "tsit5"  # tsit5 | dopri5 | dopri8 | kvaerno5
    rtol: float = 1e-6
    atol: float = 1e-9
    max_steps: int = 400_000
    adjoint: str = "recursive"  # recursive (checkpointed reverse mode) | forward | direct
    dt0: float = 1e-4
    # Reverse-mode checkpoints per solve (None: diffrax's ~sqrt(2 max_steps), 894 for the
    # default). As many as the run has steps (e.g. 40 000 for 20 s) saves the recomputation:
    # jax.grad 1.5-1.9x faster under jax 0.6 (not under 0.10; benchmarks/README.md), for
    # one solver state per checkpoint.
    checkpoints: int | None = None
    # How simulate_batch runs a batch: "map" (lax.map, one run after another), "vmap" (in
    # lockstep until the slowest lane finishes) or "auto": map on CPU, where it measured
    # 1.7-5x faster for the 17-run sweep (benchmarks/README.md), vmap on accelerators.
    # A "map" batch called with concrete values is spread over the host's CPU devices, one
    # per core (pantojax._parallel); `devices` caps how many (1: one core, as before).
    batch: str = "auto"
    devices: int | None = None

    def build(self):
        solvers = {
            "tsit5": diffrax.Tsit5,
            "dopri5": diffrax.Dopri5,
            "dopri8": diffrax.Dopri8,
            "kvaerno5": diffrax.Kvaerno5,
        }
        adjoints = {
            "recursive": lambda: diffrax.RecursiveCheckpointAdjoint(self.checkpoints),
            "forward": diffrax.ForwardMode,
            "direct": diffrax.DirectAdjoint,
        }
        if self.solver not in solvers:
            raise ValueError(f"solver must be one of {sorted(solvers)}, got {self.solver!r}")
        if self.adjoint not in adjoints:
            raise ValueError(f"adjoint must be one of {sorted(adjoints)}, got {self.adjoint!r}")
        if self.devices is not None and not (isinstance(self.devices, int) and self.devices >= 1):
            raise ValueError(f"devices must be None or an integer >= 1, got {self.devices!r}")
        if self.batch not in ("auto", "map", "vmap"):
            raise ValueError(f"batch must be 'auto', 'map' or 'vmap', got {self.batch!r}")
        ctrl = diffrax.PIDController(rtol=self.rtol, atol=self.atol)
        return solvers[self.solver](), ctrl, adjoints[self.adjoint]()


class Simulation(eqx.Module):
    """Result of a solve (leading batch axes for sweeps).

    Attributes:
        ts: save times, s.
        ys: state pytree at ts ({"x": (..., 4), "a": (..., n)}).
        channels: dict name -> array at ts (see `CHANNELS`); displacements are changes from
            static rest, positive up, as in the dataset format.
        result: diffrax's own `diffrax.RESULTS` item (batched like the runs): compare it
            with `diffrax.RESULTS.successful`, or read `message`.
        num_steps: accepted + rejected steps taken.
        finite: whether every saved state is finite.
    """

    ts: Array
    ys: dict
    channels: dict
    result: diffrax.RESULTS
    num_steps: Array
    finite: Array

    def ok(self) -> np.ndarray:
        return np.asarray(self.result == diffrax.RESULTS.successful) & np.asarray(self.finite)


@eqx.filter_jit
def _vector_field(t, y, field):
    """The field as one compiled function of (t, y, field), the field passed as diffrax's
    `args`: tracing a solve then traces the field once, where the solver's several uses of
    it (its stages, the first step's size, the dense output) each traced it again, and a
    field of the same structure is not traced again at all. A window's programs traced in
    0.80 / 1.21 s against 1.07 / 1.54 s; the compiled program runs as fast, and its results
    are the same bit for bit (the shipped dataset rebuilds byte for byte; the main job's
    fitted.json is unchanged)."""
    return field(t, y, None)


def _solve_core(field: PantographField, y0, t0, t1, ts, opts: SolverOptions):
    TRACE_COUNT["solve"] += 1
    solver, ctrl, adjoint = opts.build()
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(_vector_field),
        solver,
        t0,
        t1,
        opts.dt0,
        y0,
        args=field,
        saveat=diffrax.SaveAt(ts=ts),
        stepsize_controller=ctrl,
        max_steps=opts.max_steps,
        adjoint=adjoint,
        throw=False,
    )
    return sol.ts, sol.ys, sol.result, sol.stats["num_steps"]


def solve_states(field: PantographField, y0, t0, t1, ts, opts: SolverOptions):
    """One raw diffrax solve of `field` from `y0` over [t0, t1], saved at `ts`: returns
    (ts, ys, diffrax result, num_steps), with no checks and no sensor channels. Traceable and
    differentiable (forward mode with `SolverOptions(adjoint="forward")`); the building block
    of `simulate` and of the fit's windowed solves, which add `observe` for the channels."""
    return _solve_core(field, y0, t0, t1, ts, opts)


def observe(field: PantographField, ts, ys) -> dict:
    """Sensor channels from states, as the dataset contract defines them."""
    eq, fr = field.eq, field.model.frame

    def one(t, y):
        _, aux = field.forces(t, y)
        kin = aux["kin"]
        r, _ = field.load.input(t)
        th1, th1d, th1dd = kin.theta1, kin.theta1_dot, aux["theta1_ddot"]
        return {
            "ram_m": r,
            "head_rel_m": kin.z - eq.z,
            "frame_m": kin.y_c - eq.height,
            "base_m": base_spring_stretch(fr, th1) - base_spring_stretch(fr, eq.theta1),
            # vertical acceleration at the centre of the (uniform) lower link
            "accel_m_s2": fr.r1 * (jnp.cos(th1) * th1dd - jnp.sin(th1) * th1d**2),
            "head_m": kin.y_h - eq.y_h,
            "contact_force_N": aux["F_c"],
            "suspension_force_N": aux["F_h"],
            "contact_lost": (aux["F_c"] <= 0.0).astype(jnp.float64),
        }

    ch = jax.vmap(one)(ts, ys)
    parts = field._split(ys["a"].T)
    for e, a in zip(field.effects, parts):
        ch = e.observe(field.model, ch, a.T)
    return ch


def _finite(tree) -> Array:
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in jax.tree_util.tree_leaves(tree)]))


def _run(field, y0, t0, t1, ts, opts):
    ts_done, ys, result, steps = _solve_core(field, y0, t0, t1, ts, opts)
    # Samples the solve never reached are filled with inf by diffrax; only reached ones count.
    # A NaN parameter never shows in the state (the controller rejects every step until
    # max_steps), so the initial rate is checked too.
    reached = jnp.isfinite(ts_done)[:, None]
    finite = (
        jnp.all(jnp.isfinite(ys["x"]) | ~reached)
        & jnp.all(jnp.isfinite(ys["a"]) | ~reached)
        & _finite(y0)
        & _finite(field(t0, y0, None))
    )
    ch = observe(field, ts, ys)
    return Simulation(ts, ys, ch, result, steps, finite)


def _run_batch(fields, y0, t0, t1, ts, opts):
    if _batch_mode(opts) == "vmap":
        run = eqx.filter_vmap(_run, in_axes=(eqx.if_array(0), 0, None, None, None, None))
        return run(fields, y0, t0, t1, ts, opts)
    dynamic, static = eqx.partition(fields, eqx.is_array)

    def one(args):
        return _run(eqx.combine(args[0], static), args[1], t0, t1, ts, opts)

    if _SCAN_REMAT:
        one = jax.checkpoint(one)
    return jax.lax.map(one, (dynamic, y0))


# jax 0.6's reverse mode through lax.map of diffrax's checkpointed solve (a custom_vjp
# inside scan) returns wrong cotangents: 3-11 % off the sum of single-run gradients on
# break-away runs, while forward mode and vmap agree (measured; jax 0.10 is right).
# Rematerialising each run in the backward pass avoids it, at one more forward per run.
_SCAN_REMAT = tuple(int(v) for v in jax.__version__.split(".")[:2]) < (0, 7)


_run_jit = eqx.filter_jit(_run)
_run_vmap = eqx.filter_jit(_run_batch)


def _run_item(item, shared):
    """One member of a batch, for `map_spread`: item (field, y0), shared (t0, t1, ts, opts)."""
    return _run(item[0], item[1], *shared)


def _batch_mode(opts: SolverOptions) -> str:
    if opts.batch == "auto":
        return "map" if jax.default_backend() == "cpu" else "vmap"
    return opts.batch

# Short words for the failures a user meets; any other item reads as diffrax's own message.
_MESSAGES = (
    (diffrax.RESULTS.successful, "finished"),
    (diffrax.RESULTS.max_steps_reached, "max_steps reached"),
    (diffrax.RESULTS.dt_min_reached, "step size fell below its minimum"),
    (diffrax.RESULTS.nonlinear_divergence, "implicit solver did not converge"),
    (diffrax.RESULTS.nonlinear_max_steps_reached, "implicit solver did not converge"),
    (diffrax.RESULTS.event_occurred, "stopped by an event"),
)


def _item(sim: Simulation, i):
    """Run i's `diffrax.RESULTS` item (the whole one when unbatched)."""
    return sim.result if i is None else jax.tree_util.tree_map(lambda x: x[i], sim.result)


def message(sim: Simulation, i=None) -> str:
    fin = bool(np.asarray(sim.finite if i is None else sim.finite[i]))
    if not fin:
        return "non-finite state (check the parameters and the initial state for NaN or inf)"
    item = _item(sim, i)
    for known, words in _MESSAGES:
        if bool(item == known):
            return words
    return diffrax.RESULTS[item]


def _check(sim: Simulation, names, opts: SolverOptions):
    ok = np.atleast_1d(sim.ok())
    if ok.all():
        return
    bad = [i for i in range(ok.size) if not ok[i]]
    i = bad[0]
    j = i if np.ndim(sim.finite) else None
    msg = message(sim, j)
    max_steps = bool(_item(sim, j) == diffrax.RESULTS.max_steps_reached)
    fin = bool(np.atleast_1d(np.asarray(sim.finite))[i])
    hint = f" (max_steps={opts.max_steps}; raise it or loosen rtol)" if max_steps and fin else ""
    more = f", and {len(bad) - 1} more" if len(bad) > 1 else ""
    raise SimulationError(f"simulation of {names[i]} stopped: {msg}{hint}{more}")


def simulate(
    model: Pantograph,
    load: Load,
    *,
    height: float,
    duration: float | None = None,
    ts=None,
    sample_rate: float = 500.0,
    y0=None,
    t0: float = 0.0,
    effects: tuple[Effect, ...] = (),
    options: SolverOptions = SolverOptions(),
    throw: bool = True,
    name: str = "run",
) -> Simulation:
    """Integrate one run of the nonlinear model.

    Arguments:
        model: the pantograph parameters.
        load: `RamLoad` (test rig), `ForceLoad` or `WireLoad`.
        height: static operating control-bar height, m; the run starts at rest there
            unless `y0` is given.
        duration: seconds to simulate from `t0` (or give `ts`).
        ts: save times (default: `sample_rate` samples per second over the duration).
        y0: initial state ({"x": (4,), "a": (n,)}); default: static rest.
        effects: model augmentations (see `pantojax.Effect`).
        options: solver, tolerances, adjoint, max_steps.
        throw: raise `SimulationError` on failure (else inspect `Simulation.ok()`).
        name: names the run in error messages.

    Returns:
        A `Simulation`.
    """
    ts = _times(t0, duration, ts, sample_rate)
    field = make_field(model, load, height, effects)
    y0 = field.rest_state() if y0 is None else y0
    sim = _run_jit(field, y0, ts[0], ts[-1], ts, options)
    if throw:
        _check(sim, [name], options)
    return sim


def _times(t0, duration, ts, sample_rate):
    if ts is None:
        if duration is None or not duration > 0:
            raise ValueError(f"duration must be > 0 (or give ts), got {duration!r}")
        n = int(round(duration * sample_rate)) + 1
        ts = t0 + np.arange(n) / sample_rate
    ts = jnp.asarray(ts, dtype=jnp.float64)
    return ts


def simulate_batch(
    fields: PantographField,
    *,
    ts,
    y0=None,
    options: SolverOptions = SolverOptions(),
    throw: bool = True,
    names=None,
) -> Simulation:
    """Integrate a batch of runs in one jit-compiled call (see `SolverOptions.batch`).

    Under the sequential map on CPU, a batch of concrete values is spread over the host's
    devices, one per core (`SolverOptions.devices` caps them), with the one-device results
    bit for bit; traced inside a user's `jit` or `grad` it runs on one device.

    Arguments:
        fields: a `PantographField` whose array leaves carry a leading batch axis (build it
            with `jax.vmap` over `make_field`, or use `sweep`).
        ts: common save times.
        y0: batched initial states (default: each member's rest).
    """
    ts = jnp.asarray(ts, dtype=jnp.float64)
    if y0 is None:
        y0 = eqx.filter_vmap(lambda f: f.rest_state())(fields)
    if _batch_mode(options) == "map" and options.devices != 1 and can_spread(fields, y0, ts):
        # concrete inputs: the batch over every core (pantojax._parallel)
        shared = (ts[0], ts[-1], ts, options)
        sim = map_spread(_run_item, (fields, y0), shared, devices=options.devices)
    else:
        sim = _run_vmap(fields, y0, ts[0], ts[-1], ts, options)
    if throw:
        n = int(np.shape(sim.finite)[0])
        _check(sim, names or [f"run {i}" for i in range(n)], options)
    return sim


def sweep(
    model: Pantograph,
    *,
    frequencies,
    amplitudes=0.005,
    phases=0.0,
    height: float,
    duration: float,
    sample_rate: float = 500.0,
    params: dict | None = None,
    effects: tuple[Effect, ...] = (),
    options: SolverOptions = SolverOptions(),
    throw: bool = True,
) -> Simulation:
    """The test rig driven by ideal sine rams, batched over runs (`SolverOptions.batch`).

    `frequencies`, `amplitudes`, `phases` and each `params` entry (config key such as
    'head.K_h' -> values) broadcast against each other to one batch.

    Returns:
        A `Simulation` with a leading batch axis.
    """
    from ._keys import leaf_getter

    params = dict(params or {})
    arrays = [np.atleast_1d(np.asarray(v, dtype=float)) for v in (frequencies, amplitudes, phases)]
    parrs = [np.atleast_1d(np.asarray(v, dtype=float)) for v in params.values()]
    shape = np.broadcast_shapes(*(a.shape for a in arrays + parrs))
    if len(shape) != 1:
        raise ValueError("frequencies, amplitudes, phases and params must be 1-D or scalars")
    f, a, p = (jnp.asarray(np.broadcast_to(x, shape)) for x in arrays)
    pv = [jnp.asarray(np.broadcast_to(x, shape)) for x in parrs]
    getters = [leaf_getter(k) for k in params]

    def build(fi, ai, pi, *vals):
        m = model
        for get, v in zip(getters, vals):
            m = eqx.tree_at(get, m, v)
        return make_field(m, RamLoad(Sine(ai, fi, pi)), height, effects)

    fields = eqx.filter_vmap(build)(f, a, p, *pv)
    ts = _times(0.0, duration, None, sample_rate)
    names = [f"run {i} ({float(f[i]):g} Hz, {float(a[i]) * 1e3:g} mm)" for i in range(shape[0])]
    return simulate_batch(fields, ts=ts, options=options, throw=throw, names=names)
