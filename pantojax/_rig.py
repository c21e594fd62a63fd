"""The vector field of the full nonlinear model, and the one place every effect plugs into.

State: {"x": (theta1, theta1', y_h, y_h'), "a": extra states of the effects (may be empty)}.
Frame (A-32): I th1'' + C th1'^2 = Q, with Q = -dV/dth1 - pivot friction - F_h delta3 + effects.
Head: m y_h'' = F_h - m g - F_c + effects, where m is m_h, or the rig's reduced mass.
"""

import equinox as eqx
import jax.numpy as jnp

from ._custom_types import Array
from ._frame import conservative_torque, inertia_terms, pivot_friction_torque
from ._geometry import control_bar_height, delta3, theta1_from_height
from ._loads import Load
from ._params import Pantograph
from ._static import static_suspension_force
from ._suspension import rest_deflection, suspension_force


class Equilibrium(eqx.Module):
    """Static rest at the operating height, for a given load."""

    height: Array  # m, control-bar height y_c
    theta1: Array  # rad
    z: Array  # m, head rest deflection relative to the control bar
    y_h: Array  # m, head height
    F_h: Array  # N, suspension force at rest
    F_c: Array  # N, static contact force (the uplift, for the head mass that the load sees)


def equilibrium(model: Pantograph, height, load: Load) -> Equilibrium:
    """Static rest at control-bar height `height` (m) under `load`.

    The frame alone fixes the suspension force (Q = 0); the head rests where the stop law
    carries it; the load supplies the rest: F_c = F_h - m g.
    """
    height = jnp.asarray(height, dtype=jnp.float64)
    th1 = theta1_from_height(model.frame, height)
    Fh = static_suspension_force(model, height)
    z = rest_deflection(model.head, Fh)
    return Equilibrium(
        height=height,
        theta1=th1,
        z=z,
        y_h=height + z,
        F_h=Fh,
        F_c=Fh - load.head_mass(model) * model.g,
    )


class Kinematics(eqx.Module):
    """What an effect may read at one instant (all SI)."""

    t: Array
    theta1: Array
    theta1_dot: Array
    y_c: Array
    y_c_dot: Array
    delta3: Array
    y_h: Array
    y_h_dot: Array
    z: Array
    z_dot: Array
    ram: Array  # the load's input signal: ram (m), force (N) or wire (m)
    ram_dot: Array


class EffectTerms(eqx.Module):
    """Additive terms an effect contributes.

    torque: generalized torque on the frame, N m. head: upward force on the head mass, N.
    suspension: extra compressive force across the head suspension, N (acts on both).
    shift / shift_rate: displacement (m) added to the load's input as the head sees it
    (actuator compliance or lag, an off-nominal wire). rate: d(extra states)/dt.
    """

    torque: Array
    head: Array
    suspension: Array
    shift: Array
    shift_rate: Array
    rate: Array


class Effect(eqx.Module):
    """An augmentation of the model, exactly off at a known parameter value.

    Subclasses override `n_states` (a static count), `terms` and optionally `observe`.
    `shift` terms are evaluated first from the state alone (`input_shift`), or from the state
    and the load's input signal (`input_shift_from`, for a delayed or re-timed ram).
    """

    def n_states(self) -> int:
        return 0

    def input_shift(self, model, a, t) -> tuple[Array, Array]:
        return jnp.zeros(()), jnp.zeros(())

    def input_shift_from(self, model, a, t, load: Load) -> tuple[Array, Array]:
        """`input_shift` for effects that also read the load's signal: `load.input(t)` is its
        (value, rate) at any time t. Default: `input_shift(model, a, t)`."""
        return self.input_shift(model, a, t)

    def terms(self, model: Pantograph, kin: Kinematics, a: Array, F_h, F_c) -> EffectTerms:
        z = jnp.zeros(())
        return EffectTerms(z, z, z, z, z, jnp.zeros((self.n_states(),)))

    def observe(self, model, channels: dict, a) -> dict:
        """Transform the sensor channels (e.g. sensor lag); default: unchanged."""
        return channels


class PantographField(eqx.Module):
    """The vector field, usable as `diffrax.ODETerm(field)`."""

    model: Pantograph
    load: Load
    eq: Equilibrium
    effects: tuple[Effect, ...] = ()

    def n_extra(self) -> int:
        return sum(e.n_states() for e in self.effects)

    def _split(self, a):
        out, i = [], 0
        for e in self.effects:
            n = e.n_states()
            out.append(a[i : i + n])
            i += n
        return out

    def forces(self, t, y):
        """Everything derived from the state at time t: rates, forces and kinematics."""
        m, fr, sm = self.model, self.model.frame, self.model.smoothing
        th1, th1d, yh, yhd = y["x"][0], y["x"][1], y["x"][2], y["x"][3]
        a_parts = self._split(y["a"])
        d3 = delta3(fr, th1)
        yc = control_bar_height(fr, th1)
        ycd = d3 * th1d
        z, zd = yh - yc, yhd - ycd
        shift = jnp.zeros(())
        shift_rate = jnp.zeros(())
        for e, a in zip(self.effects, a_parts):
            s, sr = e.input_shift_from(m, a, t, self.load)
            shift, shift_rate = shift + s, shift_rate + sr
        mhead = self.load.head_mass(m)
        Fc = self.load.contact_force(t, yh - self.eq.y_h, yhd, self.eq.F_c, m, shift, shift_rate)
        Fh = suspension_force(m.head, z, zd, sm.head_velocity)
        r, rd = self.load.input(t)
        kin = Kinematics(t, th1, th1d, yc, ycd, d3, yh, yhd, z, zd, r + shift, rd + shift_rate)
        terms = [e.terms(m, kin, a, Fh, Fc) for e, a in zip(self.effects, a_parts)]
        torque = sum((tm.torque for tm in terms), jnp.zeros(()))
        head = sum((tm.head for tm in terms), jnp.zeros(()))
        susp = sum((tm.suspension for tm in terms), jnp.zeros(()))
        Fh_total = Fh + susp
        Q = (
            conservative_torque(fr, m.g, th1)
            - pivot_friction_torque(fr, th1d, sm.frame_rate)
            - Fh_total * d3
            + torque
        )
        inertia, cent = inertia_terms(fr, th1)
        th1dd = (Q - cent * th1d**2) / inertia
        yhdd = (Fh_total - mhead * m.g - Fc + head) / mhead
        rate = (
            jnp.concatenate([tm.rate for tm in terms]) if terms else jnp.zeros((0,))
        )
        dx = jnp.stack([th1d, th1dd, yhd, yhdd])
        return {"x": dx, "a": rate}, {
            "kin": kin,
            "F_c": Fc,
            "F_h": Fh_total,
            "shift": shift,
            "theta1_ddot": th1dd,
        }

    def __call__(self, t, y, args):
        return self.forces(t, y)[0]

    def rest_state(self):
        """The equilibrium state (effects start at zero extra state)."""
        x = jnp.stack([self.eq.theta1, 0.0, self.eq.y_h, 0.0])
        return {"x": x, "a": jnp.zeros((self.n_extra(),))}

    def state_from_positions(self, frame_m, head_rel_m, frame_rate=0.0, head_rel_rate=0.0):
        """A state from control-bar and relative-head displacements (and their rates) as the
        sensors see them: changes from static rest, m and m/s."""
        fr = self.model.frame
        yc = self.eq.height + frame_m
        th1 = theta1_from_height(fr, yc)
        th1d = frame_rate / delta3(fr, th1)
        yh = yc + self.eq.z + head_rel_m
        x = jnp.stack([th1, th1d, yh, frame_rate + head_rel_rate])
        return {"x": x, "a": jnp.zeros((self.n_extra(),))}


def make_field(model: Pantograph, load: Load, height, effects=()) -> PantographField:
    """The vector field for `model` under `load`, resting at control-bar `height` (m)."""
    return PantographField(model, load, equilibrium(model, height, load), tuple(effects))
