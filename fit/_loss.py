"""Window residuals of the rig model against measured traces, and their Jacobians.

Fitted parameters live in bounded log space: p = exp(log lo + (log hi - log lo) sigmoid(u)),
so every value stays positive and inside its bounds whatever step the optimiser takes.
Each window also carries two nuisance parameters, the initial frame and relative-head rates,
which the sensors do not measure.
"""

import dataclasses
import os

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from pantojax import (
    RamLoad,
    SolverOptions,
    Trace,
    can_spread,
    classic_cpu_runtime,
    cpu_devices,
    leaf_getter,
    make_field,
    map_spread,
    observe,
    solve_states,
    trace,
)

from ._windows import WindowSet


def _resolve(item):
    """A getter on the (model, effects) base: a config key such as 'rig.K_f' reads the model;
    'effects[i].name' reads field `name` of effect i; a callable is used as given."""
    if callable(item):
        return item
    if item.startswith("effects["):
        i, name = item[len("effects[") :].split("].")
        return lambda b, i=int(i), name=name: getattr(b[1][i], name)
    get = leaf_getter(item)
    return lambda b: get(b[0])


@dataclasses.dataclass(frozen=True)
class _Getters:
    """Which leaves are fitted, static under jit. Named getters (strings) compare by name, so
    two problems fitting the same leaves share one compilation."""

    items: tuple

    @property
    def fns(self):
        return tuple(_resolve(i) for i in self.items)

    def _key(self):
        return tuple(i if isinstance(i, str) else ("callable", id(i)) for i in self.items)

    def __hash__(self):
        return hash(self._key())

    def __eq__(self, other):
        return isinstance(other, _Getters) and self._key() == other._key()


class Problem(eqx.Module):
    """A fit problem: the base pytree (model, effects), which leaves are fitted and how.

    `base` is a (Pantograph, tuple of Effects) pair; fitted leaf i is named by `getters`
    (a config key, 'effects[i].field', or a callable on the base).
    """

    base: tuple
    log_lo: jax.Array
    log_hi: jax.Array
    scale: jax.Array  # (C,) 1 / typical size of each channel, 1/m
    height: float = eqx.field(static=True)
    getters: _Getters = eqx.field(static=True)
    channels: tuple = eqx.field(static=True)
    options: SolverOptions = eqx.field(static=True)
    # each window's channels compared up to a constant (its mean residual taken out): the
    # sensors' offsets profiled out of the fit, for records whose recorder drifts
    free_offsets: bool = eqx.field(static=True, default=False)

    def to_params(self, u):
        s = jax.nn.sigmoid(u)
        return jnp.exp(self.log_lo + (self.log_hi - self.log_lo) * s)

    def from_params(self, p):
        s = (jnp.log(p) - self.log_lo) / (self.log_hi - self.log_lo)
        s = jnp.clip(s, 1e-12, 1 - 1e-12)
        return jnp.log(s) - jnp.log1p(-s)

    def dparams_du(self, u):
        s = jax.nn.sigmoid(u)
        return self.to_params(u) * (self.log_hi - self.log_lo) * s * (1 - s)

    def build(self, u):
        p = self.to_params(u)
        base = self.base
        for i, get in enumerate(self.getters.fns):
            base = eqx.tree_at(get, base, p[i])
        return base


def make_problem(model, effects, getters, bounds, *, height, channels, scale, options):
    lo = np.log([b[0] for b in bounds])
    hi = np.log([b[1] for b in bounds])
    return Problem(
        base=(model, tuple(effects)),
        log_lo=jnp.asarray(lo),
        log_hi=jnp.asarray(hi),
        scale=jnp.asarray(scale, dtype=jnp.float64),
        height=float(height),
        getters=_Getters(tuple(getters)),
        channels=tuple(channels),
        options=options,
    )


def window_arrays(w: WindowSet) -> dict:
    out = {
        "t": jnp.asarray(w.t),
        "ram": jnp.asarray(w.ram),
        "target": jnp.asarray(w.target),
        "mask": jnp.asarray(w.mask),
        "pos0": jnp.asarray(w.pos0),
    }
    if w.ram_rate is not None:
        out["ram_rate"] = jnp.asarray(w.ram_rate)
    if w.response_filter is not None:
        out["response_filter"] = jnp.asarray(w.response_filter)
    return out


def hermite_trace(ts, values, rates) -> Trace:
    """A `Trace` through samples with given slopes (cubic Hermite): the smoothed ram, whose
    rate is known, without the half-sample lag of backward-difference slopes."""
    h = ts[1:] - ts[:-1]
    y0, y1, m0, m1 = values[:-1], values[1:], rates[:-1], rates[1:]
    s = (y1 - y0) / h
    c = (3 * s - 2 * m0 - m1) / h
    d = (m0 + m1 - 2 * s) / h**2
    coeffs = tuple(x[:, None] for x in (d, c, m0, y0))
    return Trace(diffrax.CubicInterpolation(ts, coeffs))


def simulate_window(prob: Problem, u, v, win, options=None):
    """Model channels over one window: dict name -> (n,), plus an ok flag; with a
    "response_filter" (n, n) in `win`, the response channels are seen through it."""
    model, effects = prob.build(u)
    t = win["t"]
    ram = (
        hermite_trace(t, win["ram"], win["ram_rate"]) if "ram_rate" in win else trace(t, win["ram"])
    )
    field = make_field(model, RamLoad(ram), prob.height, effects)
    # v: frame and head rates [, offsets of the two measured start positions [, initial
    # values of the effects' first extra states]]
    pos = win["pos0"] if v.shape[0] <= 2 else win["pos0"] + v[2:4]
    y0 = field.state_from_positions(pos[0], pos[1], v[0], v[1])
    if v.shape[0] > 4:
        y0 = {"x": y0["x"], "a": y0["a"].at[: v.shape[0] - 4].set(v[4:])}
    _, ys, result, _ = solve_states(field, y0, t[0], t[-1], t, options or prob.options)
    ch = observe(field, t, ys)
    if "response_filter" in win:  # the response channels seen as the recorder saw them
        ch = {**ch, **{c: win["response_filter"] @ ch[c] for c in prob.channels}}
    ok = (result == diffrax.RESULTS.successful) & jnp.all(jnp.isfinite(ys["x"]))
    return ch, ok


def _weigh(prob: Problem, ch, ok, win):
    sim = jnp.stack([ch[c] for c in prob.channels])
    r = (sim - win["target"]) * win["mask"] * prob.scale[:, None]
    if prob.free_offsets:
        seen = (win["mask"] > 0).astype(r.dtype)
        n = jnp.maximum(jnp.sum(seen, axis=1, keepdims=True), 1.0)
        r = (r - jnp.sum(r, axis=1, keepdims=True) / n) * seen
    r = jnp.where(ok, r, 0.0)
    return r.reshape(-1)


def window_residual(prob: Problem, u, v, win, options=None):
    """Weighted residual (C * n,) of one window; zeros where data are missing."""
    ch, ok = simulate_window(prob, u, v, win, options)
    return _weigh(prob, ch, ok, win), ok


CHUNK = 16  # windows per compiled call: one compilation serves every window set
# Sequential map under the classic CPU runtime, lockstep vmap otherwise
# (see pantojax.classic_cpu_runtime).
_MAP = os.environ.get("PANTOJAX_WINDOW_MAP") or ("map" if classic_cpu_runtime() else "vmap")


def _map(f, *xs):
    if _MAP == "vmap":
        return jax.vmap(f)(*xs)
    return jax.lax.map(lambda a: f(*a), xs)


def _forward(prob: Problem) -> SolverOptions:
    """The solver settings of the batched window programs: forward-mode adjoint. These
    programs are evaluated or forward-differentiated, never reverse-differentiated, and a
    plain while loop is cheaper to trace, lower and run than a checkpointed one."""
    return dataclasses.replace(prob.options, adjoint="forward")


def weighed_jacfwd(f, argnums):
    """`jax.jacfwd(f, argnums, has_aux=True)` for `f` returning (r, aux), also returning r:
    the residual and its Jacobian from one trace and one solve (the primal of the
    forward-mode pass), where `r, aux = f(...)` beside `jacfwd` traces and runs the solve
    twice. That primal is not bit for bit the plain solve's (see `_jacobian_one`)."""

    def g(*args):
        r, aux = f(*args)
        return r, (r, aux)

    jac = jax.jacfwd(g, argnums=argnums, has_aux=True)

    def both(*args):
        J, (r, aux) = jac(*args)
        return r, J, aux

    return both


def _simulate_one(vw, pu):
    """One window's weighted residual, ok flag and model channels: a single program behind
    both `residuals` and `window_channels`, so each problem traces one primal solve."""
    prob, u = pu
    v, w = vw
    ch, ok = simulate_window(prob, u, v, w, _forward(prob))
    return _weigh(prob, ch, ok, w), ok, ch


def _jacobian_one(vw, pu):
    """One window's Jacobians dr/du and dr/dv by forward mode. The residual itself comes
    from the plain solve (`_simulate_one`, the solve `residuals` runs), so the fit's costs
    compare like with like: the forward-mode pass's own primal takes its steps in another
    program and differs from the plain solve by up to the solver's tolerance (4e-6 of the
    residual in a window with impacts), enough to change the fit's last steps
    (`weighed_jacfwd` serves where that does not matter)."""
    prob, u = pu
    v, w = vw
    fwd = _forward(prob)

    def f(uu, vv):
        return window_residual(prob, uu, vv, w, fwd)[0]

    return jax.jacfwd(f, argnums=(0, 1))(u, v)


@eqx.filter_jit
def _simulate(prob: Problem, u, V, W):
    return _map(lambda v, w: _simulate_one((v, w), (prob, u)), V, W)


@eqx.filter_jit
def _jacobians(prob: Problem, u, V, W):
    return _map(lambda v, w: _jacobian_one((v, w), (prob, u)), V, W)


# The per-window function behind each chunked call, for spreading a chunk over the host's
# CPU devices (pantojax._parallel); a function without one here runs on one device.
_PER_WINDOW = {_simulate: _simulate_one, _jacobians: _jacobian_one}


def _chunked(fn, prob, u, V, W, *, one=None, shared=None):
    """Apply a vmapped window function in fixed-size chunks (the last one padded by
    repeating its final window), so any number of windows reuses one compilation and memory
    stays bounded. Under the sequential map with several host devices, a chunk holds CHUNK
    windows per device and is spread over them (the same per-device shape, one compilation).
    `one(item, shared)` is the per-window function to spread (default: `_PER_WINDOW[fn]`) and
    `shared` what every window sees (default: the problem and u)."""
    one = one or _PER_WINDOW.get(fn)
    shared = (prob, jnp.asarray(u)) if shared is None else shared
    spread = one is not None and _MAP == "map" and can_spread(shared, V, W)
    size = CHUNK * (len(cpu_devices()) if spread else 1)
    K = V.shape[0]
    outs = []
    for i in range(0, K, size):
        j = min(i + size, K)
        idx = np.minimum(np.arange(i, i + size), j - 1)
        Vc = jnp.asarray(V)[idx]
        Wc = jax.tree_util.tree_map(lambda x: x[idx], W)
        if spread:
            out = map_spread(one, (Vc, Wc), shared)
        else:
            out = fn(prob, jnp.asarray(u), Vc, Wc)
        outs.append(jax.tree_util.tree_map(lambda x: np.asarray(x)[: j - i], out))
    return jax.tree_util.tree_map(lambda *xs: np.concatenate(xs, axis=0), *outs)


def residuals(prob: Problem, u, V, W):
    """All windows: r (K, C*n), ok (K,) as numpy arrays."""
    r, ok, _ = _chunked(_simulate, prob, u, V, W)
    return r, ok


def linearize(prob: Problem, u, V, W, known=None):
    """r (K, m), A = dr/du (K, m, P), B = dr/dv (K, m, N), ok (K,), by forward mode (N = 2
    nuisance rates per window, or more: see `simulate_window`). `known`: (r, ok) at this
    very (u, V, W) from `residuals` (an optimiser's accepted trial), so that only the
    Jacobians are solved for; the result is the same bit for bit."""
    r, ok = residuals(prob, u, V, W) if known is None else known
    A, B = _chunked(_jacobians, prob, u, V, W)
    return r, A, B, ok


def window_channels(prob: Problem, u, V, W):
    """Model channels for every window: dict name -> (K, n), ok (K,)."""
    _, ok, ch = _chunked(_simulate, prob, u, V, W)
    return ch, ok
