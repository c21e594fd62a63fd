"""Which: refits of the leading candidates on training runs and their held-out comparison."""

from __future__ import annotations

import dataclasses
import math
import time

import jax.numpy as jnp
import numpy as np

from pantojax import InputError

from .._loss import (
    residuals,
    window_arrays,
)
from .._optimise import FitFailed, LMState, fit_nuisance
from .._run import (
    band_gaps,
    evaluate,
    run_lm,
    total_gap,
)
from .._threads import thread_map
from .._windows import WindowSet
from . import effects as _effects
from . import starts as _starts
from .baseline import _inside, _problem, bound_side


@dataclasses.dataclass
class Outcome:
    """A model (baseline or augmented) fitted on the training runs and judged on the test."""

    name: str
    prob: object
    u: np.ndarray
    params: dict
    rss: float
    n: int
    gap: float
    by_band: dict
    per_run: dict
    iterations: int
    seconds: float
    model_ch: dict
    V: np.ndarray
    n_state: int = 0  # per-window initial effect states among the nuisance
    # candidate name -> (((Leaf, getter key), ...), offset of its nuisance states or None)
    keymap: dict = dataclasses.field(default_factory=dict)


NUISANCE_ITERATIONS = 20  # per-window refinement of the nuisance with the globals fixed


def harmonic_rates(W: WindowSet, freqs) -> np.ndarray:
    """Start-rate estimates (K, 2) of frame_m and head_rel_m from a least-squares fit of
    each window's data by harmonics of f / 2 (to 4 f) and a line, differentiated at the
    window's start: better than a local polynomial when a window holds few samples per
    period."""
    out = np.array(W.rate0, dtype=float)
    for k in range(W.n_windows):
        f = freqs[W.run_ids[W.run[k]]]
        t = W.t[k] - W.t[k][0]
        for j, c in enumerate(("frame_m", "head_rel_m")):
            if c not in W.channels:
                continue
            ci = W.channels.index(c)
            m = W.mask[k, ci] > 0
            cols, dcols = [np.ones_like(t), t], [0.0, 1.0]
            for h in (0.5, 1.0, 1.5, 2.0, 3.0, 4.0):
                w = 2 * np.pi * h * f
                if h * f < 0.4 / (t[1] - t[0]) and len(cols) + 2 < m.sum() / 3:
                    cols += [np.cos(w * t), np.sin(w * t)]
                    dcols += [0.0, w]
            X = np.stack(cols, axis=1)
            coef, *_ = np.linalg.lstsq(X[m], W.target[k, ci][m], rcond=None)
            out[k, j] = float(np.dot(coef, dcols))
    return out


def _best_start(prob, u, W: WindowSet, starts):
    """Per window, the starting nuisance (of several) with the smallest residual."""
    Wa = window_arrays(W)
    best, cost = None, None
    for V in starts:
        r, ok = residuals(prob, jnp.asarray(u), jnp.asarray(V), Wa)
        c = np.where(np.asarray(ok), np.sum(np.asarray(r) ** 2, axis=1), np.inf)
        if best is None:
            best, cost = np.array(V), c
        else:
            better = c < cost
            best[better], cost[better] = np.asarray(V)[better], c[better]
    return best


def _evaluate(prob, u, W: WindowSet, V0, freqs=None):
    """`fit._run.evaluate` from the better of two rate estimates per window, after a longer
    refinement of the per-window nuisance (4 or more per window here; in impacting regimes
    the default 8 steps can stop short)."""
    if freqs is not None:
        V1 = np.array(V0)
        V1[:, :2] = harmonic_rates(W, freqs)
        V0 = _best_start(prob, u, W, [V0, V1])
    V = fit_nuisance(prob, u, V0, window_arrays(W), iterations=NUISANCE_ITERATIONS)
    return evaluate(prob, u, W, V=V, refine=False)


def _nuisance0(W: WindowSet, n_state: int) -> np.ndarray:
    """Starting nuisance of every diagnosis window: the two rate estimates, zero offsets of
    the two measured start positions (whose sensor noise would otherwise leave a transient
    in every window), then zero initial effect states."""
    return np.concatenate([W.rate0, np.zeros((W.rate0.shape[0], 2 + n_state))], axis=1)


def _fit_and_judge(
    name, prob, start, *, W_train, W_test, spec, iterations, ds, log, n_state=0, freqs=None
):
    t0 = time.perf_counter()
    sp = dataclasses.replace(spec, max_iterations=iterations)
    u0 = np.asarray(prob.from_params(jnp.asarray(start)))
    V0 = _nuisance0(W_train, n_state)
    if freqs is not None:
        V1 = np.array(V0)
        V1[:, :2] = harmonic_rates(W_train, freqs)
        V0 = _best_start(prob, u0, W_train, [V0, V1])
    state = LMState(u=u0, V=V0, lam=1e-2, iteration=0, cost=math.nan, history=[])
    res = run_lm(prob, start, W_train, sp, state=state)
    u = res.state.u
    ev = _evaluate(prob, u, W_test, _nuisance0(W_test, n_state), freqs)
    r, _ = residuals(prob, jnp.asarray(u), jnp.asarray(ev.V), window_arrays(W_test))
    rss = float(np.sum(np.asarray(r) ** 2))
    n = int(W_test.mask.sum())
    p = np.asarray(prob.to_params(jnp.asarray(u)))
    params = {str(k): float(v) for k, v in zip(prob.getters.items, p)}
    secs = time.perf_counter() - t0
    log(f"  {name}: {res.n_iterations} iterations, held-out gap {total_gap(ev):.4f} ({secs:.0f} s)")
    return Outcome(
        name,
        prob,
        u,
        params,
        rss,
        n,
        total_gap(ev),
        band_gaps(spec, ds, ev),
        ev.per_run,
        res.n_iterations,
        secs,
        ev.model,
        ev.V,
        n_state,
    )


@dataclasses.dataclass(frozen=True)
class Part:
    """One effect of a joint refit: its candidate, the starting values of its leaves
    (amplitude, then extras; leaf space) and the grid value its effect is built with."""

    cand: object
    leaves: tuple
    grid: float | None = None
    alternatives: tuple = ()  # other starting leaf tuples (`Candidate.starts`)


def part_from_column(c, col) -> Part:
    """A candidate started from its score column: the one-step estimate of its amplitude,
    a mode's frequency at the best grid point, any other extra leaf at its off value."""
    a = c.amplitude
    vals = [_inside(col["one_step_leaf"], a.lo, a.hi, 0.02)]
    for j, e in enumerate(c.extra):
        g = col["grid_value"] if (c.grid and j == 0) else e.off
        vals.append(_inside(g, e.lo, e.hi, 0.01))
    leaves = (a, *c.extra)
    alts = tuple(
        tuple(_inside(v, lf.lo, lf.hi, 0.01) for v, lf in zip(alt, leaves)) for alt in c.starts
    )
    return Part(c, tuple(vals), col["grid_value"], alts)


def part_from_outcome(part: Part, o: Outcome) -> Part:
    """The same effect started where a refit left it."""
    leaves, _ = o.keymap[part.cand.name]
    vals = tuple(_inside(o.params[k], lf.lo, lf.hi, 0.005) for lf, k in leaves)
    grid = vals[1] if part.cand.grid else part.grid
    return Part(part.cand, vals, grid)


def refit_joint(parts, *, base_model, base_keys, base_vals, spec, prep_like, W_train, W_test,
                ds, opts, options, log, freqs=None, free_offsets=False):
    """Refit the baseline parameters together with every effect of `parts` on W_train
    (effects with per-window state nuisance first, so their states lead the nuisance);
    judge on W_test."""
    keys = list(base_keys)
    bounds = [spec.bounds[k] for k in keys]
    start = [base_vals[k] for k in keys]
    effects, keymap, n_state = [], {}, 0
    slots, alts = (), ()
    for p in sorted(parts, key=lambda q: 0 if q.cand.state_nuisance else 1):
        c = p.cand
        leaves = (c.amplitude, *c.extra)
        if c.is_model_leaf:
            ks = [lf.key for lf in leaves]
        else:
            slot = len(effects)
            effects.append(c.single(p.leaves[0], p.grid))
            ks = [lf.at(slot) for lf in leaves]
        keymap[c.name] = (tuple(zip(leaves, ks)), n_state if c.state_nuisance else None)
        n_state += c.state_nuisance
        if p.alternatives:
            slots, alts = tuple(range(len(start), len(start) + len(leaves))), p.alternatives
        keys += ks
        bounds += [(lf.lo, lf.hi) for lf in leaves]
        start += list(p.leaves)
    options = _effects.stiff_options(options, [p.cand for p in parts])
    prob = _problem(base_model, tuple(effects), keys, bounds, prep_like, options)
    if free_offsets:
        prob = dataclasses.replace(prob, free_offsets=True)
    if alts:  # a start from the data where the one-step estimate does not lead
        V0 = _nuisance0(W_train, n_state)
        V1 = np.array(V0)
        V1[:, :2] = harmonic_rates(W_train, freqs) if freqs is not None else V0[:, :2]
        tries = _starts.with_config_baseline(start, [spec.start[k] for k in base_keys], slots,
                                             alts)
        start = _starts.pick_start(prob, tries, W_train, [V0, V1], log)
    o = _fit_and_judge(
        " + ".join(p.cand.name for p in parts),
        prob,
        np.asarray(start),
        W_train=W_train,
        W_test=W_test,
        spec=spec,
        iterations=opts.refit_iterations,
        ds=ds,
        log=log,
        n_state=n_state,
        freqs=freqs,
    )
    o.keymap = keymap
    return o


def switched_off(c, o: Outcome) -> bool:
    """Whether candidate `c`'s amplitude ended at its lower bound in the refit `o`: the
    effect is off there (another effect of the refit does its work)."""
    leaves, _ = o.keymap[c.name]
    a, akey = leaves[0]
    return bound_side(o.params[akey], a.lo, a.hi, 0.01) == "lower"


def refit_validity(c, o: Outcome, W_test: WindowSet, freqs) -> str | None:
    """None for a genuine refit of candidate `c` (one effect of the refit `o`); else why its
    held-out improvement cannot be credited to the effect: its amplitude ended at a bound
    (its physical end excepted), a mode's damping ratio ended at its lower bound (a structure
    damps its modes; a mode driven to no damping is a resonator tuned onto some narrow
    residual), or (effects with per-window initial states) the initial
    deflections fitted on the held-out windows exceed what the base motion could drive:
    3 x A x the largest steady-state gain w_e^2 / |w^2 - w_e^2 + 2 i zeta w w_e| over the
    window's excitation harmonics w_e (f/2 to 3f), A its largest measured displacement (with
    a tiny modal mass, a huge free oscillation per window fits anything)."""
    leaves, s0 = o.keymap[c.name]
    a, akey = leaves[0]
    leaf = o.params[akey]
    side = bound_side(leaf, a.lo, a.hi, 0.01)
    if side == "lower" or (side == "upper" and not a.hi_is_physical):
        return f"{a.name} ended at its bound"
    for lf, k in leaves:
        if lf.key.endswith(".zeta") and bound_side(o.params[k], lf.lo, lf.hi, 0.03) == "lower":
            return (f"{lf.name} ended at its lower bound: an undamped resonance that fits a "
                    "narrow residual, not a structure's mode")
    if s0 is not None:
        w = 2 * np.pi * o.params[leaves[1][1]]
        zeta = next((o.params[k] for lf, k in leaves if lf.key.endswith(".zeta")),
                    _effects.MODE_ZETA)
        for k in range(W_test.n_windows):
            amp = float(np.max(np.abs(W_test.target[k]))) + 1e-12
            f = freqs[W_test.run_ids[W_test.run[k]]]
            we = 2 * np.pi * f * np.array([0.5, 1.0, 2.0, 3.0])
            gain = we**2 / np.abs(w**2 - we**2 + 2j * zeta * w * we)
            q_max = 3.0 * amp * float(np.max(gain))
            if abs(o.V[k, 4 + s0]) > q_max or abs(o.V[k, 5 + s0]) > w * q_max:
                return "initial deflection fitted beyond what the excitation drives"
    return None


def split_test(prep, ds, opts):
    """Training and test runs for the refit comparison.

    Test: `diagnose.test_hz` when given; else every second held-out run in frequency order
    (so both halves span the band); with fewer than two held-out runs, every second run of
    all runs. Training: every other run (the config's fitted runs among them).
    """
    freq = {r.id: r.frequency_hz for r in ds.runs}
    if opts.test_hz:
        test = [r.id for r in ds.runs if any(abs(r.frequency_hz - h) < 1e-6 for h in
                                             opts.test_hz)]
        if not test:
            raise InputError(
                f"diagnose.test_hz {list(opts.test_hz)} names no run (runs are at "
                f"{sorted(set(freq.values()))} Hz)",
                where="diagnose.test_hz",
            )
    else:
        held = sorted(prep.heldout_ids, key=lambda r: freq[r])
        pool = held if len(held) >= 2 else sorted(freq, key=lambda r: freq[r])
        test = pool[1::2]
    train = [r.id for r in ds.runs if r.id not in test]
    if not train:
        raise InputError("no run left to train on after the test split", where="diagnose")
    return train, test


def refit_all(jobs, ctx, log) -> dict:
    """The refits of one step, each job (name, the effects to refit jointly as `Part`s, the
    baseline values to start from), run in a thread per core: a refit spends most of its
    time tracing and compiling its own programs (one Python thread each) while the others'
    solves run on the host devices. Each refit is independent, so the outcomes are those of
    running them one after another; their log lines come in `jobs` order. Returns name ->
    `Outcome` (failed refits left out)."""
    spec = ctx["spec"]

    def one(job):
        name, parts, base_vals = job
        lines = []
        try:
            o = refit_joint(
                parts, base_model=ctx["model0"],
                base_keys=spec.parameters, base_vals=base_vals, spec=spec,
                prep_like=ctx["prep"], W_train=ctx["W_train"], W_test=ctx["W_test"],
                ds=ctx["ds"], opts=ctx["opts"], options=ctx["options"], log=lines.append,
                freqs=ctx["freqs"], free_offsets=ctx["free_offsets"],
            )
        except FitFailed as e:
            lines.append(f"  {name}: refit failed ({e})")
            o = None
        return o, lines

    results = thread_map(one, jobs)
    outcomes = {}
    for (name, _, _), (o, lines) in zip(jobs, results):
        for line in lines:
            log(line)
        if o is not None:
            outcomes[name] = o
    return outcomes
