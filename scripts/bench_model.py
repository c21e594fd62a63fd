"""The bench model behind the synthetic BS129 sweep: pantojax's rig model plus the hardware
effects a lumped identification model leaves out.

This file is deliberately separate from any catalogue of effects in `pantojax` or `fit`:
the gap-diagnosis tool must be tested on data that it did not generate with its own
formulas. Everything here plugs into `pantojax.PantographField` through the `Effect` hook.

Effects (all displacements are changes from static rest, positive up, SI units):

- `RigDrive`: the hydraulic ram and the head structure, Secs. 3.2 and 3.5. The command
  (`RamCommand`: a sine with 2nd/3rd harmonic distortion) drives the ram piston p through a
  closed-loop servo (second order, natural frequency f_servo, damping zeta_servo) with a
  finite hydraulic stiffness K_servo, so the head's reaction force pushes the piston off its
  command: the ram LVDT (`ram_m`) records p, impacts included. The head structure is two
  flexible elements in series: the piston drives a head-centre mass m_s through a spring
  K_s (damper c_s), and m_s drives the reduced head mass m_red through an inner spring
  K_2 = K_f K_s / (K_s - K_f), so that the two in series have the model's static head-flex
  stiffness K_f. The fitted model knows only the single spring K_f from the ram to m_red.
- `StopElement`: the true suspension stop. The real unit is a precompressed spring held on
  hard stops (Fig. 3.2): it does not move until the compressive force exceeds BRKWY, then
  follows BRKWY - K_h z. Eq. (3.1)'s 1 mm exponential transition (which makes the model
  separate slightly at low frequency, Sec. 3.5) is replaced by the stops' stiffness K_hstf,
  rounded over `width`.
- `LinkMode`: a bending mode of the upper link coupled to the control bar, the structural
  flexibility the thesis blames for the failure of the lumped model above 14 Hz: a modal
  mass m_l on a spring tuned to f_l (damping zeta_l), excited by control-bar motion and
  feeding its force back. Its mass is taken out of the rigid control-bar mass, so the frame
  is exactly as heavy as the lumped frame at low frequency and the static balance is
  unchanged; above f_l it acts as a vibration absorber on the frame.

Sensor noise, A/D quantisation and the anti-alias filter are applied afterwards, in numpy,
by `scripts/make_bs129_sweep.py`.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp

import pantojax as pj
from pantojax import Effect, EffectTerms, Equilibrium, PantographField, Signal


def _f(x):
    return jnp.asarray(x, dtype=jnp.float64)


class RamCommand(Signal):
    """The ram's command: a sine with 2nd and 3rd harmonics, faded in over `ramp_s`.

    value = e(t) A [sin(w t) + h2 sin(2 w t + phi2) + h3 sin(3 w t + phi3)], with the
    envelope e(t) = (1 - cos(pi t / ramp_s)) / 2 for t < ramp_s, then 1.
    """

    amplitude: jnp.ndarray = eqx.field(converter=_f)  # m, fundamental amplitude
    frequency: jnp.ndarray = eqx.field(converter=_f)  # Hz, actual (not nominal) frequency
    h2: jnp.ndarray = eqx.field(converter=_f)  # 1, 2nd harmonic relative to the fundamental
    phi2: jnp.ndarray = eqx.field(converter=_f)  # rad
    h3: jnp.ndarray = eqx.field(converter=_f)  # 1, 3rd harmonic relative to the fundamental
    phi3: jnp.ndarray = eqx.field(converter=_f)  # rad
    ramp_s: jnp.ndarray = eqx.field(converter=_f)  # s, fade-in time

    def __call__(self, t):
        w = 2.0 * jnp.pi * self.frequency
        s = jnp.sin(w * t) + self.h2 * jnp.sin(2 * w * t + self.phi2)
        s = s + self.h3 * jnp.sin(3 * w * t + self.phi3)
        sd = w * (
            jnp.cos(w * t)
            + 2 * self.h2 * jnp.cos(2 * w * t + self.phi2)
            + 3 * self.h3 * jnp.cos(3 * w * t + self.phi3)
        )
        u = jnp.clip(t / self.ramp_s, 0.0, 1.0)
        ramping = t < self.ramp_s
        e = jnp.where(ramping, 0.5 * (1.0 - jnp.cos(jnp.pi * u)), 1.0)
        ed = jnp.where(ramping, 0.5 * jnp.pi / self.ramp_s * jnp.sin(jnp.pi * u), 0.0)
        return self.amplitude * e * s, self.amplitude * (ed * s + e * sd)


class RigDrive(Effect):
    """Servo ram loaded by the head, and a two-element head structure (see module doc).

    States: (p, p', s, s'): ram piston and head-centre mass, m and m/s from rest. The
    `RamLoad` must carry the same `command`; its spring K_f then sees s instead of the command.
    """

    command: RamCommand
    f_servo: jnp.ndarray = eqx.field(converter=_f)  # Hz, closed-loop servo natural frequency
    zeta_servo: jnp.ndarray = eqx.field(converter=_f)  # 1, closed-loop servo damping ratio
    K_servo: jnp.ndarray = eqx.field(converter=_f)  # N/m, ram stiffness against its load
    m_s: jnp.ndarray = eqx.field(converter=_f)  # kg, head-centre mass (ram side of K_f)
    K_s: jnp.ndarray = eqx.field(converter=_f)  # N/m, piston to head-centre spring
    c_s: jnp.ndarray = eqx.field(converter=_f)  # N s/m, in parallel with K_s
    F_c0: jnp.ndarray = eqx.field(converter=_f)  # N, static force in K_f (from the rest state)

    def n_states(self) -> int:
        return 4

    def input_shift(self, model, a, t):
        c, cd = self.command(t)
        return a[2] - c, a[3] - cd

    def terms(self, model, kin, a, F_h, F_c):
        p, pd, s, sd = a[0], a[1], a[2], a[3]
        c, cd = self.command(kin.t)
        # the dynamic load on the piston (positive pulls it down)
        F_ram = self.K_s * (p - s) + self.c_s * (pd - sd)
        w = 2.0 * jnp.pi * self.f_servo
        pdd = w**2 * (c - p - F_ram / self.K_servo) + 2.0 * self.zeta_servo * w * (cd - pd)
        sdd = (F_ram + (F_c - self.F_c0)) / self.m_s
        z = jnp.zeros(())
        return EffectTerms(z, z, z, z, z, jnp.stack([pd, pdd, sd, sdd]))

    def observe(self, model, channels, a):
        out = dict(channels)
        out["ram_m"] = a[:, 0]  # the ram LVDT sees the piston, not the command
        out["head_centre_m"] = a[:, 2]
        return out


def stop_spring_force(head: pj.Head, z, width):
    """Compressive force of the true stop element, N: BRKWY - K_h z broken away (z < 0),
    BRKWY - K_hstf z on the stops (z > 0), the corner rounded over `width` (m)."""
    return head.brkwy - head.Kh * z - (head.Khstf - head.Kh) * pj.smooth_ramp(z, width)


def stop_rest_deflection(head: pj.Head, force, width, iterations: int = 60):
    """The z at which the stop element carries `force` (N), by bisection on [-0.05, w]."""
    lo, hi = jnp.asarray(-0.05), jnp.asarray(head.w)
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        above = stop_spring_force(head, mid, width) > force  # F decreases with z
        lo, hi = jnp.where(above, mid, lo), jnp.where(above, hi, mid)
    return 0.5 * (lo + hi)


class StopElement(Effect):
    """The true stop law in place of Eq. (3.1)'s exponential transition (see module doc).
    Damping and Coulomb friction stay those of the model's suspension."""

    width: jnp.ndarray = eqx.field(converter=_f)  # m, rounding of the stop corner

    def terms(self, model, kin, a, F_h, F_c):
        true = stop_spring_force(model.head, kin.z, self.width)
        extra = true - pj.spring_force(model.head, kin.z)
        z = jnp.zeros(())
        return EffectTerms(z, z, extra, z, z, jnp.zeros((0,)))


class LinkMode(Effect):
    """Upper-link bending mode on the control bar (see module doc).

    State: (x, x'): the modal mass's displacement from rest, m and m/s. The bench frame's
    control-bar mass is reduced by m_l, and this effect carries the modal mass's weight.
    """

    m_l: jnp.ndarray = eqx.field(converter=_f)  # kg, modal mass
    f_l: jnp.ndarray = eqx.field(converter=_f)  # Hz, natural frequency on a fixed bar
    zeta_l: jnp.ndarray = eqx.field(converter=_f)  # 1, modal damping ratio
    height: jnp.ndarray = eqx.field(converter=_f)  # m, control-bar height at rest

    def n_states(self) -> int:
        return 2

    def terms(self, model, kin, a, F_h, F_c):
        x, xd = a[0], a[1]
        w = 2.0 * jnp.pi * self.f_l
        dyc = kin.y_c - self.height
        # dynamic force of the mode on the bar, up
        F = self.m_l * (w**2 * (x - dyc) + 2.0 * self.zeta_l * w * (xd - kin.y_c_dot))
        torque = (F - self.m_l * model.g) * kin.delta3
        z = jnp.zeros(())
        return EffectTerms(torque, z, z, z, z, jnp.stack([xd, -F / self.m_l]))

    def observe(self, model, channels, a):
        out = dict(channels)
        out["link_mode_m"] = a[:, 0]
        return out


class Bench(eqx.Module):
    """Every bench-model parameter beyond the pantograph's own (see module doc)."""

    f_servo: jnp.ndarray = eqx.field(converter=_f)  # Hz
    zeta_servo: jnp.ndarray = eqx.field(converter=_f)  # 1
    K_servo: jnp.ndarray = eqx.field(converter=_f)  # N/m
    m_s: jnp.ndarray = eqx.field(converter=_f)  # kg
    K_s: jnp.ndarray = eqx.field(converter=_f)  # N/m
    c_s: jnp.ndarray = eqx.field(converter=_f)  # N s/m
    stop_width: jnp.ndarray = eqx.field(converter=_f)  # m
    m_l: jnp.ndarray = eqx.field(converter=_f)  # kg
    f_l: jnp.ndarray = eqx.field(converter=_f)  # Hz
    zeta_l: jnp.ndarray = eqx.field(converter=_f)  # 1
    stop_element: bool = eqx.field(static=True, default=True)
    link_mode: bool = eqx.field(static=True, default=True)
    rig_drive: bool = eqx.field(static=True, default=True)


def inner_spring(K_f, K_s):
    """The head structure's inner spring K_2 (N/m) that gives K_f in series with K_s."""
    return K_f * K_s / (K_s - K_f)


def bench_field(model: pj.Pantograph, bench: Bench, command: RamCommand, height) -> PantographField:
    """The bench's vector field for one run, resting at control-bar `height` (m).

    Arguments:
        model: the lumped pantograph with the bench's true values (K_h, B_h, BRKWY, K_f,
            m_red ...); the control-bar mass is reduced here by the link mode's m_l, and K_f
            split into K_s and the inner spring (K_s must exceed K_f).
        bench: the extra effects' parameters.
        command: the ram command of this run.
        height: operating height, m.

    Returns:
        A `pantojax.PantographField`, starting at rest (`field.rest_state()`).
    """
    height = jnp.asarray(height, dtype=jnp.float64)
    load = pj.RamLoad(command)
    # The static balance is the lumped model's: the link mode carries its own weight.
    th1 = pj.theta1_from_height(model.frame, height)
    Fh = pj.uplift(model, height, head_mass=0.0)  # the suspension force that holds the frame
    if bench.stop_element:
        z = stop_rest_deflection(model.head, Fh, bench.stop_width)
    else:
        z = pj.rest_deflection(model.head, Fh)
    F_c0 = Fh - model.rig.m_red * model.g
    m = model
    if bench.rig_drive:
        # K_f is the ram-to-head static stiffness; RamLoad's spring is the inner element.
        m = eqx.tree_at(lambda p: p.rig.Kf, m, inner_spring(model.rig.Kf, bench.K_s))
    eq = Equilibrium(height=height, theta1=th1, z=z, y_h=height + z, F_h=Fh, F_c=F_c0)
    effects = []
    if bench.rig_drive:
        effects.append(
            RigDrive(
                command,
                bench.f_servo,
                bench.zeta_servo,
                bench.K_servo,
                bench.m_s,
                bench.K_s,
                bench.c_s,
                F_c0,
            )
        )
    if bench.stop_element:
        effects.append(StopElement(bench.stop_width))
    if bench.link_mode:
        m = eqx.tree_at(lambda p: p.frame.mc, m, m.frame.mc - bench.m_l)
        effects.append(LinkMode(bench.m_l, bench.f_l, bench.zeta_l, height))
    return PantographField(m, load, eq, tuple(effects))
