"""A catalogue of candidate unmodelled effects, for the sim-to-real gap diagnosis.

Each candidate is a physical augmentation of the rig model that is *exactly* off at a known
value of one "amplitude" leaf (its trajectories are then bit-for-bit those of the baseline),
with a first derivative of the outputs at that value that is finite and, in general,
nonzero, so a score (Lagrange-multiplier) test at the fitted baseline can see it without
refitting. Most are small `pantojax.Effect` Modules that add a force, a state or a sensor
transform through the rig's effect hook; four are leaves the model already has (impact
damping, head and frame Coulomb friction, the stop law's transition width).

| name | physics | amplitude leaf (off value); + also refitted |
| --- | --- | --- |
| `link_mode` | upper-link bending mode at the control bar (Sec. 3.5) | m_l, kg (0); + f_l |
| `bar_flex` | the control bar flexing in the load path (Sec. 3.5) | phi_b, 1 (0); + f_b, m_b |
| `head_mode` | head-structure mode on the reduced head mass (Sec. 3.5) | m_s, kg (0); + f_s |
| `stop_element` | a true stop, stiff and sharp (Sec. 3.5) | head.w, m (config); + K_hstf |
| `impact_damping` | extra damping moving into the stops (Fig. 3.5) | head.B_imp, N s/m (0) |
| `head_friction` | head-suspension Coulomb friction off its estimate | head.B_hc, N (config) |
| `frame_friction` | base-pivot Coulomb friction off its estimate (Ch.4) | frame.B_bc, Nm (config) |
| `ram_delay` | the head sees the ram late or early | delay, s (0) |
| `time_base` | the ram record's time base scaled by (1 + eps) | eps (0) |
| `sensor_lag_frame` | first-order lag of the frame DCDT | tau, s (0) |
| `sensor_lag_head` | first-order lag of the head LVDT | tau, s (0) |
| `sensor_lag_both` | one first-order lag on both response channels | tau, s (0) |

The two modes and the flexing bar have no natural frequency at which they are "off", so the
score test is run on a grid of frequencies (`mode_grid`, for the bar `bar_grid`), each grid
point one tested column; the refit starts at the best one and fits the frequency too. Both
modes and the bar *redistribute* mass that the lumped model already counts rigidly (the
link's and the bar's mass is in the frame, the flexible members' in m_red), as a modal model
of a flexible member does: a mode far above the excitation then moves rigidly and changes
nothing, one far below decouples and leaves its mass behind. Their damping ratio is fixed
(`MODE_ZETA`).

Signed parameters (the ram delay) are stored as a positive leaf plus a fixed offset, because
the fit works in bounded log space.
"""

from __future__ import annotations

import dataclasses
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from pantojax import (
    Effect,
    EffectTerms,
    conservative_torque,
    delta3,
    inertia_terms,
    model_leaf,
    pivot_friction_torque,
    static_suspension_force,
    suspension_force,
    theta1_from_height,
)
from pantojax import as_float64 as _f

NAMES = (
    "link_mode",
    "bar_flex",
    "head_mode",
    "stop_element",
    "impact_damping",
    "head_friction",
    "frame_friction",
    "ram_delay",
    "time_base",
    "sensor_lag_frame",
    "sensor_lag_head",
    "sensor_lag_both",
)  # the catalogue's candidates, in its order
MODE_ZETA = 0.05  # damping ratio of the candidate modes (light structural damping)
DELAY_OFFSET_S = 0.02  # leaf = delay + offset, so the delay may be negative down to -offset


def _zero():
    return jnp.zeros(())


def _size(x) -> int:
    return int(np.prod(jnp.shape(x)))


def _per(x, n):
    """A field broadcast to one entry per mode (or bar)."""
    return jnp.broadcast_to(jnp.reshape(x, (-1,)), (n,))


def _frame_with_mass_off(model, kin, F_h, M, G):
    """The torque that turns the rigid frame's th1'' into that of a frame whose control bar
    has lost mass M to a part on a spring, which pushes on the bar with the extra force G
    (so: (I - M d3^2) th1'' + (C - M d3 d3') th1'^2 = Q + d3 G, Q the rigid frame's torque
    with the suspension force F_h), written so that it is exactly 0 when M = G = 0.
    Returns (torque, y_c'')."""
    fr, sm = model.frame, model.smoothing
    th1, th1d = kin.theta1, kin.theta1_dot
    d3, dd3 = jax.jvp(lambda t: delta3(fr, t), (th1,), (jnp.ones_like(th1),))
    inertia, cent = inertia_terms(fr, th1)
    Q0 = (
        conservative_torque(fr, model.g, th1)
        - pivot_friction_torque(fr, th1d, sm.frame_rate)
        - F_h * d3
    )
    # I (th1''_new - th1''_rigid)
    num = inertia * G + M * (inertia * dd3 * th1d**2 + d3 * (Q0 - cent * th1d**2))
    torque = d3 * num / (inertia - M * d3**2)
    th1dd = (Q0 + torque - cent * th1d**2) / inertia
    return torque, d3 * th1dd + dd3 * th1d**2


class _Modes(Effect):
    """A bank of modal masses m on springs tuned to f with damping ratio zeta: the fields,
    the states (deflections q, rates q', starting at zero) and the modes' spring forces."""

    m_kg: jax.Array = eqx.field(converter=_f)  # kg, modal mass(es)
    f_hz: jax.Array = eqx.field(converter=_f)  # Hz, natural frequency on a fixed support
    zeta: jax.Array = eqx.field(converter=_f, default=MODE_ZETA)  # 1, modal damping ratio

    def n_states(self) -> int:
        return 2 * _size(self.m_kg)

    def _modal(self, a):
        """(q, q', w, zeta, total modal mass M, summed spring force), one entry per mode."""
        n = _size(self.m_kg)
        m = jnp.reshape(self.m_kg, (n,))
        f, zeta = _per(self.f_hz, n), _per(self.zeta, n)
        q, qd = a[:n], a[n:]
        w = 2.0 * jnp.pi * f
        F = m * (w**2 * q + 2.0 * zeta * w * qd)
        return q, qd, w, zeta, jnp.sum(m), jnp.sum(F)


class LinkMode(_Modes):
    """Bending modes of the frame links seen at the control bar, each a modal mass m on a
    spring tuned to f (damping ratio zeta) relative to the bar.

    States: q, q' (the modal masses' deflections relative to the bar, m and m/s), starting
    at zero. The modal mass is taken out of the frame's rigid control-bar mass (the lumped
    model already counts it), so the frame's equation becomes
    (I - M d3^2) th1'' + (C - M d3 d3') th1'^2 = Q + d3 sum(F), with F = m (w^2 q + 2 zeta w q')
    the modes' spring forces on the bar; it enters the rig as the torque that turns the
    baseline acceleration into that one. `m_kg`, `f_hz` may be arrays (a bank of modes).
    Exact alone; with other effects active, their torques and suspension forces are left out
    of the redistributed inertia (a second-order error).
    """

    def terms(self, model, kin, a, F_h, F_c):
        q, qd, w, zeta, M, Fs = self._modal(a)
        torque, ycdd = _frame_with_mass_off(model, kin, F_h, M, Fs)
        qdd = -(w**2) * q - 2.0 * zeta * w * qd - ycdd
        z = _zero()
        return EffectTerms(torque, z, z, z, z, jnp.concatenate([qd, qdd]))


class HeadMode(_Modes):
    """Bending modes of the head structure carried by the reduced head mass m_red: modal
    mass m on a spring tuned to f relative to the head mass.

    States: q, q' relative to the head mass, starting at zero. The modal mass comes out of
    m_red (the rig's lumped head mass), so the head's equation becomes
    (m_red - M) y_h'' = F_h - m_red g - F_c + sum(m (w^2 q + 2 zeta w q')) (the modal mass's
    weight hangs on its spring). For the test rig, whose head mass is `model.rig.m_red`.
    """

    def terms(self, model, kin, a, F_h, F_c):
        q, qd, w, zeta, M, Fs = self._modal(a)
        mh = model.rig.m_red
        N = F_h - mh * model.g - F_c
        head = (mh * Fs + M * N) / (mh - M)  # exactly 0 when m = 0
        yhdd = (N + head) / mh
        qdd = -(w**2) * q - 2.0 * zeta * w * qd - yhdd
        z = _zero()
        return EffectTerms(z, head, z, z, z, jnp.concatenate([qd, qdd]))


class BarFlex(Effect):
    """The control bar flexing in the load path: the head suspension is carried by a bar
    (mass m on a link spring tuned to f, damping ratio zeta, on the rigid frame's control-bar
    point), the suspension's force passes through that spring into the frame, and the sensors
    read the flexing bar (the frame DCDT its height, the head LVDT the head relative to it).

    A stiff load path has no finite parameter at which it is off (a stiffer spring is a
    singular limit), so the bar is given a share phi of the load path: a share phi of the
    suspension acts between the head and the bar, the rest between the head and the rigid
    frame; the bar's mass phi m and its spring phi m (2 pi f)^2 scale with it; the sensors
    read the rigid point plus phi times the bar's deflection. phi = 1 is the whole load path
    through the bar (the physical case of one flexible bar); phi = 0 is exactly off (the
    bar's terms all carry a factor phi) with a finite first derivative there. In between it
    is a bar that carries part of the suspension (a suspension on several attachment points,
    some on the flexing section).

    States: q, q' (the bar's deflection relative to the rigid control-bar point, m and m/s;
    at phi = 0 it still moves but reaches nothing), starting at zero. With z = y_h - y_c:

        bar:    q'' = -w^2 q - 2 zeta w q' + (F_0 - F_h(z - q, z' - q')) / m - y_c''
        head:   suspension force (1 - phi) F_h(z, z') + phi F_h(z - q, z' - q')
        frame:  (I - phi m d3^2) th1'' + (C - phi m d3 d3') th1'^2
                    = Q - phi d3 (F_0 - m w^2 q - 2 zeta m w q') (the bar's link force, its
                      weight taken out of the rigid frame with its mass)

    with F_0 the suspension force at static rest (the frame's static balance at `height`),
    which the link spring carries at q = 0. The bar's mass comes out of the rigid frame's
    control-bar mass (the lumped model already counts it), as for `LinkMode`. Exact alone;
    with other effects active, their torques are left out of the redistributed inertia (a
    second-order error). `phi`, `f_hz`, `m_kg` may be arrays (several bars for the score
    test; their first-order terms add).
    """

    phi: jax.Array = eqx.field(converter=_f)  # 1, share of the load path through the bar
    f_hz: jax.Array = eqx.field(converter=_f)  # Hz, bar on its link spring, frame held
    m_kg: jax.Array = eqx.field(converter=_f)  # kg, the bar's mass
    height: float = eqx.field(static=True, default=2.0)  # m, static rest (for F_0)
    zeta: jax.Array = eqx.field(converter=_f, default=MODE_ZETA)  # 1, link damping ratio

    def n_states(self) -> int:
        return 2 * _size(self.phi)

    def _bars(self, a):
        n = _size(self.phi)
        phi = jnp.reshape(self.phi, (n,))
        w = 2.0 * jnp.pi * _per(self.f_hz, n)
        return phi, w, _per(self.m_kg, n), _per(self.zeta, n), a[:n], a[n:]

    def terms(self, model, kin, a, F_h, F_c):
        phi, w, m, zeta, q, qd = self._bars(a)
        F_b = suspension_force(model.head, kin.z - q, kin.z_dot - qd, model.smoothing.head_velocity)
        susp = jnp.sum(phi * (F_b - F_h))  # exactly 0 at phi = 0
        F0 = static_suspension_force(model, jnp.asarray(self.height, dtype=jnp.float64))
        link = F0 - m * (w**2 * q + 2.0 * zeta * w * qd)  # the link springs' forces
        # the frame gets the link force instead of phi F_b, and loses the bar's mass
        torque, ycdd = _frame_with_mass_off(
            model, kin, F_h + susp, jnp.sum(phi * m), jnp.sum(phi * (F_b - link))
        )
        qdd = -(w**2) * q - 2.0 * zeta * w * qd + (F0 - F_b) / m - ycdd
        z = _zero()
        return EffectTerms(torque, z, susp, z, z, jnp.concatenate([qd, qdd]))

    def observe(self, model, channels, a):
        out = dict(channels)
        n = _size(self.phi)
        if jnp.ndim(a) < 2:
            return out
        phi = jnp.reshape(self.phi, (n,))
        dq = a[..., :n] @ phi  # what the sensors see of the bar's deflection
        out["frame_m"] = channels["frame_m"] + dq
        out["head_rel_m"] = channels["head_rel_m"] - dq
        return out


class RamDelay(Effect):
    """The head sees the ram `delay` seconds late (negative: early): a servo lag, or a skew
    between the ram's recorder channel and the responses. delay = shifted_s - offset_s."""

    shifted_s: jax.Array = eqx.field(converter=_f)  # s, delay + offset_s (> 0)
    offset_s: float = eqx.field(static=True, default=DELAY_OFFSET_S)

    def input_shift_from(self, model, a, t, load):
        tau = self.shifted_s - self.offset_s
        r1, rd1 = load.input(t - tau)
        r0, rd0 = load.input(t)
        return r1 - r0, rd1 - rd0


class TimeBase(Effect):
    """The ram record runs on a time base scaled by kappa = 1 + eps against the responses
    (both recorded from t = 0): at time t the head sees the recorded ram at kappa t. Within a
    window that is a delay growing with the window's start time plus a slight frequency
    error. (At eps != 0 the first eps t0 seconds of a window read the ram trace extrapolated.)
    """

    kappa: jax.Array = eqx.field(converter=_f)  # 1, time-scale factor (off at 1)

    def input_shift_from(self, model, a, t, load):
        eps = self.kappa - 1.0
        r1, rd1 = load.input(t + eps * t)
        r0, rd0 = load.input(t)
        return r1 - r0, self.kappa * rd1 - rd0


class SensorLag(Effect):
    """A first-order lag tau of one sensor: the channel reads y with tau y' + y = x, the
    lag's transfer function 1 / (1 + tau s). It is applied to the saved samples (timed by a
    clock state) by the trapezoidal (Tustin) rule, written for the lag error e = y - x:

        e_i (tau/dt + 1/2) = e_(i-1) (tau/dt - 1/2) - (tau/dt) (x_i - x_(i-1)),

    started in the lag's steady state for the window's initial slope, e_0 = -tau x'(0). At
    tau = 0 every e_i is 0 (y is x exactly); de/dtau there is -x' (the first-order form
    x - tau x'); at tau > 0 the phase and gain are the continuous lag's, to the rule's
    frequency warping (1.7 % in tau at a quarter of the Nyquist frequency)."""

    tau_s: jax.Array = eqx.field(converter=_f)  # s, lag time constant (off at 0)
    # the lagged channel, or a tuple of channels lagged alike (one recorder's filter)
    channel: str | tuple = eqx.field(static=True, default="frame_m")

    def n_states(self) -> int:
        return 1

    def terms(self, model, kin, a, F_h, F_c):
        z = _zero()
        return EffectTerms(z, z, z, z, z, jnp.ones((1,)))

    def observe(self, model, channels, a):
        out = dict(channels)
        names = self.channel if isinstance(self.channel, tuple) else (self.channel,)
        for name in names:
            out[name] = self._lagged(channels[name], a[..., 0])
        return out

    def _lagged(self, x, t):
        if jnp.ndim(x) == 0 or jnp.shape(x)[-1] < 3:
            return x
        tau = self.tau_s
        dt = t[1:] - t[:-1]
        ok = dt > 0
        r = tau / jnp.where(ok, dt, 1.0)
        dx = x[1:] - x[:-1]
        # initial slope: three-point one-sided difference (uniform spacing assumed there)
        h = jnp.where(ok[0], dt[0], 1.0)
        slope0 = (-3.0 * x[0] + 4.0 * x[1] - x[2]) / (2.0 * h)
        e0 = -tau * slope0

        def step(e, inp):
            ri, dxi, oki = inp
            e_new = (e * (ri - 0.5) - ri * dxi) / (ri + 0.5)
            e_new = jnp.where(oki, e_new, e)
            return e_new, e_new

        _, es = jax.lax.scan(step, e0, (r, dx, ok))
        return x + jnp.concatenate([e0[None], es])


# --------------------------------------------------------------------------------------------
# The catalogue


@dataclasses.dataclass(frozen=True)
class Leaf:
    """One parameter of a candidate: a leaf of the (model, effects) base.

    Attributes:
        key: a config key ('head.B_imp') or 'effects[{i}].field' with {i} the effect's slot.
        name: short name for reports.
        unit: physical unit.
        off: leaf value at which the effect is exactly off.
        lo, hi: refit bounds on the leaf (> 0; the fit works in bounded log space).
        one_sided: only leaf > off is physical (a mass, a damper, a lag).
        offset: physical value = leaf - offset (signed parameters).
        hi_is_physical: the upper bound is a physical end (the whole load path), not a
            fit that ran away: ending there leaves a refit valid.
    """

    key: str
    name: str
    unit: str
    off: float
    lo: float
    hi: float
    one_sided: bool
    offset: float = 0.0
    hi_is_physical: bool = False

    def physical(self, leaf: float) -> float:
        return float(leaf) - self.offset

    def at(self, slot: int) -> str:
        return self.key.format(i=slot)


@dataclasses.dataclass(frozen=True)
class Candidate:
    """One candidate effect (a family of columns when it has a frequency grid).

    Attributes:
        name: identifier used in the JSON document.
        title: one line for reports.
        physics: what it is, in a sentence.
        amplitude: the leaf the score test perturbs (exactly off at `amplitude.off`).
        extra: leaves refitted with it (a mode's frequency first, started at the best grid
            value; any other started at its `off` value).
        grid: for modes: the frequencies (Hz) at which the score test is run.
        make: builds the effect (None for model leaves): make(amplitude_leaf, grid_values).
        state_nuisance: initial values of the effect's first extra states that a refit
            treats as per-window nuisance parameters, like the rates (a mode's deflection and
            its rate, which no sensor sees).
        starts: alternative starting leaf tuples (amplitude, extras...) for a refit besides
            the one-step estimate; the refit starts from the one whose training residual is
            lowest (`fit.diagnose.starts`): for effects far from linear in their leaves.
    """

    name: str
    title: str
    physics: str
    amplitude: Leaf
    extra: tuple = ()
    grid: tuple = ()
    make: object = None
    state_nuisance: int = 0
    starts: tuple = ()

    @property
    def is_model_leaf(self) -> bool:
        return self.make is None

    @property
    def n_columns(self) -> int:
        return max(len(self.grid), 1)

    def bank(self):
        """The effect at its off value, with the whole grid (for the score test)."""
        if self.make is None:
            return None
        if not self.grid:
            return self.make(self.amplitude.off, None)
        return self.make(np.full(self.n_columns, self.amplitude.off), np.asarray(self.grid))

    def single(self, amplitude: float, grid_value: float | None = None):
        """The effect with one amplitude (and one grid value), for a refit."""
        if self.make is None:
            return None
        return self.make(amplitude, grid_value)


def mode_grid(f_min_hz: float, f_max_hz: float, rate_hz: float, ratio: float = 1.2):
    """Candidate mode frequencies: geometric, from 0.7 x the lowest excitation (>= 2 Hz) to
    1.6 x the highest (its harmonics), below a fifth of the residual sample rate."""
    lo = max(2.0, 0.7 * f_min_hz)
    hi = min(1.6 * f_max_hz, rate_hz / 5.0)
    if hi <= lo:
        return (round(lo, 3),)
    n = int(math.floor(math.log(hi / lo) / math.log(ratio))) + 1
    return tuple(round(lo * ratio**k, 3) for k in range(n))


def bar_grid(grid, rate_hz: float | None, ratio: float = 1.2):
    """Frequencies for the flexing bar: the mode grid continued up to a fifth of the sample
    rate (a bar in the load path is stiff: its frequency may lie well above the excitation,
    where its quasi-static deflection under the suspension's force still shows)."""
    grid = tuple(float(g) for g in grid)
    if rate_hz is None:
        return grid
    out = list(grid)
    while out[-1] * ratio <= rate_hz / 5.0:
        out.append(round(out[-1] * ratio, 3))
    return tuple(out)


def catalogue(
    model,
    *,
    height: float,
    grid: tuple,
    fitted_keys=(),
    rate_hz: float | None = None,
) -> list[Candidate]:
    """The candidates for a baseline `model` at operating `height` (m).

    Arguments:
        model: the baseline `Pantograph` (its configured values are the off values of the
            model-leaf candidates).
        height: static control-bar height, m (bounds the link mode's mass).
        grid: mode frequencies for the score test, Hz (see `mode_grid`).
        fitted_keys: config keys the baseline already fits; candidates on them are dropped.
        rate_hz: the residual's sample rate (extends the flexing bar's grid; see `bar_grid`).

    Returns:
        The list of `Candidate`s, in a fixed order.
    """
    th1 = theta1_from_height(model.frame, jnp.asarray(height, dtype=jnp.float64))
    inertia, _ = inertia_terms(model.frame, th1)
    M_F = float(inertia / delta3(model.frame, th1) ** 2)
    m_red = float(model.rig.m_red)
    m_bar = min(float(model.frame.mc), 0.4 * M_F)  # the control bar's own mass, to start
    grid = tuple(float(g) for g in grid)
    f_lo, f_hi = min(grid) / 1.5, max(grid) * 1.5
    bgrid = bar_grid(grid, rate_hz)
    out = [
        Candidate(
            "link_mode",
            "link structural mode at the control bar",
            "a bending mode of the frame links (modal mass on a tuned spring at the control"
            " bar, mass taken from the rigid frame)",
            Leaf("effects[{i}].m_kg", "m_l", "kg", 0.0, 1e-3, 0.5 * M_F, True),
            (Leaf("effects[{i}].f_hz", "f_l", "Hz", 0.0, f_lo, f_hi, False),),
            grid,
            lambda m, f: LinkMode(m, f),
            2,
        ),
        Candidate(
            "bar_flex",
            "control-bar flexibility in the load path",
            "the control bar flexing on the frame (bar mass on a link spring; the suspension's"
            " force passes through it; the sensors read the flexing bar)",
            Leaf("effects[{i}].phi", "phi_b", "1", 0.0, 1e-3, 1.0, True, hi_is_physical=True),
            (
                Leaf("effects[{i}].f_hz", "f_b", "Hz", 0.0, f_lo, 1.5 * max(bgrid), False),
                Leaf("effects[{i}].m_kg", "m_b", "kg", m_bar, 0.02 * M_F, 0.5 * M_F, False),
            ),
            bgrid,
            lambda p, f: BarFlex(p, f, m_bar, height=float(height)),
            2,
        ),
        Candidate(
            "head_mode",
            "head-structure flexibility (mode on the head mass)",
            "a bending mode of the head structure (modal mass on a tuned spring, carried by"
            " the reduced head mass)",
            Leaf("effects[{i}].m_kg", "m_s", "kg", 0.0, 1e-4, 0.6 * m_red, True),
            (Leaf("effects[{i}].f_hz", "f_s", "Hz", 0.0, f_lo, f_hi, False),),
            grid,
            lambda m, f: HeadMode(m, f),
            2,
        ),
    ]

    def leaf(key, name, unit, lo_factor, hi_factor, floor, ceiling):
        v = float(model_leaf(model, key))
        if v > 0:
            return Leaf(key, name, unit, v, max(v * lo_factor, floor), v * hi_factor, False)
        return Leaf(key, name, unit, 0.0, floor, ceiling, True)

    stiff = () if "head.K_hstf" in fitted_keys else (
        leaf("head.K_hstf", "K_hstf", "N/m", 0.2, 100.0, 1e3, 1e8),
    )
    model_cands = [
        (
            "stop_element",
            "true stop element (stiffer and sharper stops)",
            "the suspension's stops: their Region II transition width w (w -> 0 is a true"
            " stop instead of the stiffening spring of Eq. (3.1)) and their stiffness K_hstf,"
            " freed together",
            leaf("head.w", "w", "m", 0.01, 5.0, 1e-6, 5e-3),
            stiff,
        ),
        (
            "impact_damping",
            "impact-region damping",
            "extra viscous damping while the head moves into the stops (Fig. 3.5)",
            leaf("head.B_imp", "B_imp", "Ns/m", 0.01, 100.0, 0.1, 2e4),
            (),
        ),
        (
            "head_friction",
            "head-suspension Coulomb friction",
            "Coulomb friction in the head suspension away from its configured value",
            leaf("head.B_hc", "B_hc", "N", 0.01, 20.0, 0.01, 200.0),
            (),
        ),
        (
            "frame_friction",
            "frame Coulomb friction",
            "Coulomb friction at the base pivot away from its configured value",
            leaf("frame.B_bc", "B_bc", "Nm", 0.01, 50.0, 0.01, 50.0),
            (),
        ),
    ]
    for name, title, physics, lf, extra in model_cands:
        if lf.key in fitted_keys:
            continue
        starts = stop_starts(lf, extra) if name == "stop_element" else ()
        out.append(Candidate(name, title, physics, lf, extra, starts=starts))
    out += [
        Candidate(
            "ram_delay",
            "ram timing (actuator lag or recorder skew)",
            "the head sees the recorded ram late (or early) by a fixed delay",
            Leaf(
                "effects[{i}].shifted_s",
                "delay",
                "s",
                DELAY_OFFSET_S,
                DELAY_OFFSET_S - 0.015,
                DELAY_OFFSET_S + 0.015,
                False,
                DELAY_OFFSET_S,
            ),
            make=lambda x, _=None: RamDelay(x),
        ),
        Candidate(
            "time_base",
            "time-base error of the ram record",
            "the ram channel's time axis is scaled by (1 + eps) against the responses",
            Leaf("effects[{i}].kappa", "eps", "1", 1.0, 0.995, 1.005, False, 1.0),
            make=lambda x, _=None: TimeBase(x),
        ),
        Candidate(
            "sensor_lag_frame",
            "frame sensor (DCDT) lag",
            "a first-order lag of the frame displacement sensor",
            Leaf("effects[{i}].tau_s", "tau_frame", "s", 0.0, 1e-5, 0.03, True),
            make=lambda x, _=None: SensorLag(x, "frame_m"),
        ),
        Candidate(
            "sensor_lag_head",
            "head sensor (LVDT) lag",
            "a first-order lag of the relative head displacement sensor",
            Leaf("effects[{i}].tau_s", "tau_head", "s", 0.0, 1e-5, 0.03, True),
            make=lambda x, _=None: SensorLag(x, "head_rel_m"),
        ),
        Candidate(
            "sensor_lag_both",
            "response recorder lag (both sensors alike)",
            "one first-order lag on both response channels (their recorder's filter; the ram"
            " recorded without it)",
            Leaf("effects[{i}].tau_s", "tau_both", "s", 0.0, 1e-5, 0.03, True),
            make=lambda x, _=None: SensorLag(x, ("frame_m", "head_rel_m")),
        ),
    ]
    return out


# a true stop: 1-30 x stiffer than the stiffening spring, its transition 1-30 x narrower
STOP_WIDTH_FACTORS = (1.0, 0.1, 0.03)
STOP_STIFFNESS_FACTORS = (1.0, 10.0, 30.0)


def stop_starts(w: Leaf, extra: tuple) -> tuple:
    """Starting (w, K_hstf) pairs for the stop's refit: a real stop is an order of magnitude
    stiffer and narrower than the configured law, where the one-step estimate of w at the
    configured stiffness does not lead (the stiffness only shows once w is small)."""
    if not extra or w.off <= 0:
        return ()
    k = extra[0]
    out = []
    for fw in STOP_WIDTH_FACTORS:
        for fk in STOP_STIFFNESS_FACTORS:
            if fw == 1.0 and fk == 1.0:
                continue
            out.append((min(max(w.off * fw, w.lo), w.hi), min(max(k.off * fk, k.lo), k.hi)))
    return tuple(out)


def by_name(cands, name: str) -> Candidate:
    for c in cands:
        if c.name == name:
            return c
    raise KeyError(name)
