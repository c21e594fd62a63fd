"""The effects of the diagnosis's catalogue (`fit.diagnose.effects`) as `pantojax.Effect`
Modules: the candidate modes (`LinkMode`, `HeadMode`), the control bar flexing in the load path
(`BarFlex`), friction that sticks (`HeadStiction`, `FrameStiction`), the ram's timing
(`RamDelay`, `TimeBase`) and a first-order sensor lag (`SensorLag`). Each adds a force, a
state or a sensor transform through the rig's effect hook and is exactly off at its
amplitude's off value (its trajectories are then bit-for-bit those of the baseline);
`fit.diagnose.effects` documents the physics and the leaves."""

from __future__ import annotations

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
    pivot_friction_torque,
    static_suspension_force,
    suspension_force,
)
from pantojax import as_float64 as _f

MODE_ZETA = 0.05  # damping ratio of the candidate modes (light structural damping)
# pre-sliding displacement of the sticking head friction (`HeadStiction`), m, and of the
# base pivot's (`FrameStiction`), rad (d y_c / d th1 ~ 3 m at the control bar). The head's:
# rigsim's 8 N Dahl friction (1 um) was named alone with 0.991 of the excess at 5 um, 0.963
# at 10 um, and at 20 um with 0.883 and two small stand-ins after it; a simulation at 5 um
# takes about 4 times the steps of one without it (benchmarks/README_diagnose.md)
STICTION_Z0_M = 5e-6
STICTION_Z0_RAD = 7e-6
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


def _dahl(b, v, z0):
    """The Dahl law of `HeadStiction` and `FrameStiction` for a bristle deflection b (the
    state) under the sliding rate v with pre-sliding displacement z0: (the bristle's share
    s = b / z0 of its full deflection, which scales the friction; the rate b' as a state
    rate)."""
    s = b / z0
    return s, jnp.reshape(v - jnp.abs(v) * s, (1,))


class HeadStiction(Effect):
    """Coulomb friction in the head suspension that sticks: a Dahl law (a bristle that
    deflects elastically before the suspension slides), next to the model's own smoothed
    sign, which never sticks (below its velocity width it is a viscous damper of
    B_hc / width, and creeps). With s the bristle's deflection as a share of its
    pre-sliding displacement z0, and v = z' the suspension's relative rate,

        s' = (v - |v| s) / z0,    force across the suspension -F s (against the sliding),

    so s runs to sign(v) within a few z0 of sliding and holds the suspension with the
    stiffness F / z0 while it sticks. State: the deflection s z0 (m, so that the solver's
    tolerances treat it as they treat the positions), starting at zero. Exactly off at F = 0
    (s moves but reaches nothing), with a first derivative there of -s along the baseline's
    motion. z0 is fixed (`STICTION_Z0_M`): small enough that the suspension sticks (F / z0
    is 1.6 MN/m at 8 N, far above K_h) and that the approach to sliding is nearly sharp,
    large enough that the state's rate |v| / z0 stays within the explicit solver's reach."""

    force_n: jax.Array = eqx.field(converter=_f)  # N, Coulomb force (off at 0)
    z0_m: float = eqx.field(static=True, default=STICTION_Z0_M)  # m, pre-sliding displacement

    def n_states(self) -> int:
        return 1

    def terms(self, model, kin, a, F_h, F_c):
        s, rate = _dahl(a[0], kin.z_dot, self.z0_m)  # the state: the deflection s z0, m
        z = _zero()
        return EffectTerms(z, z, -self.force_n * s, z, z, rate)


class FrameStiction(Effect):
    """Coulomb friction at the base pivot that sticks: `HeadStiction`'s Dahl law on the
    frame's angle, b' = th1' - |th1'| b / z0 (b the bristle's deflection, rad), torque
    -T b / z0 on the frame, beside the model's smoothed sign B_bc. Exactly off at T = 0."""

    torque_nm: jax.Array = eqx.field(converter=_f)  # N m, Coulomb torque (off at 0)
    z0_rad: float = eqx.field(static=True, default=STICTION_Z0_RAD)  # rad, pre-sliding

    def n_states(self) -> int:
        return 1

    def terms(self, model, kin, a, F_h, F_c):
        s, rate = _dahl(a[0], kin.theta1_dot, self.z0_rad)
        z = _zero()
        return EffectTerms(-self.torque_nm * s, z, z, z, z, rate)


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
