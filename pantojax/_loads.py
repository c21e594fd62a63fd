"""How the head is loaded: the test rig's ram, a prescribed contact force, or a wire.

Every load is a Module with `head_mass(model)` and `contact_force(t, dy_h, dy_h_dot, F_c0,
model)`, where dy_h is the head's displacement from its static rest and F_c0 the static
contact force that holds the pantograph at its operating height. F_c presses down on the
head (positive in contact). The time signals are Modules too (an ideal sine or a recorded
trace), so a batch of runs is a batch of pytrees and vmaps.
"""

import diffrax
import equinox as eqx
import jax.numpy as jnp
import numpy as np

from ._custom_types import Array, ArrayLike
from ._params import Pantograph, _f
from ._smooth import smooth_ramp, smooth_step

CONTACTS = ("wire", "spring", "rig")  # the loads `make_load` builds, by name
RAM_STROKE_M = 0.05  # the test rig's ram stroke, m (the thesis drove 0.3-1 cm)


class Signal(eqx.Module):
    """A scalar signal of time, returning (value, rate)."""

    def __call__(self, t: ArrayLike) -> tuple[Array, Array]:
        raise NotImplementedError


class Sine(Signal):
    """amplitude * sin(2 pi frequency t + phase)."""

    amplitude: Array = eqx.field(converter=_f)  # signal units (m or N)
    frequency: Array = eqx.field(converter=_f)  # Hz
    phase: Array = eqx.field(converter=_f, default=0.0)  # rad

    def __call__(self, t):
        w = 2.0 * jnp.pi * self.frequency
        arg = w * t + self.phase
        return self.amplitude * jnp.sin(arg), self.amplitude * w * jnp.cos(arg)


class Trace(Signal):
    """A recorded signal through C1 cubic Hermite interpolation (diffrax), so the ram's
    velocity exists for the head-flex damper and the solver sees no kinks at samples."""

    interp: diffrax.CubicInterpolation

    def __call__(self, t):
        return self.interp.evaluate(t), self.interp.derivative(t)


def trace(ts: ArrayLike, values: ArrayLike) -> Trace:
    """A `Trace` through samples (ts strictly increasing; values finite)."""
    ts = jnp.asarray(ts, dtype=jnp.float64)
    ys = jnp.asarray(values, dtype=jnp.float64)[:, None]
    coeffs = diffrax.backward_hermite_coefficients(ts, ys)
    return Trace(diffrax.CubicInterpolation(ts, coeffs))



class Load(eqx.Module):
    def head_mass(self, model: Pantograph) -> Array:
        return model.head.mh

    def input(self, t):
        """The driving signal (value, rate) at t: ram (m), force (N) or wire (m)."""
        raise NotImplementedError

    def contact_force(self, t, dyh, dyh_dot, F_c0, model, shift=0.0, shift_rate=0.0):
        raise NotImplementedError


def _scalar(v):
    return jnp.reshape(v, ())


class RamLoad(Load):
    """The test rig (Secs. 3.2, 3.5): the ram is rigidly attached to the head centre and
    imposes its displacement through the head structure, a linear spring K_f (with damper
    c_f) on the reduced head mass. Two-sided: the contact force may pull."""

    ram: Signal

    def head_mass(self, model):
        return model.rig.m_red

    def input(self, t):
        r, rd = self.ram(t)
        return _scalar(r), _scalar(rd)

    def contact_force(self, t, dyh, dyh_dot, F_c0, model, shift=0.0, shift_rate=0.0):
        r, rd = self.input(t)
        r, rd = r + shift, rd + shift_rate
        return F_c0 + model.rig.Kf * (dyh - r) + model.rig.cf * (dyh_dot - rd)


class ForceLoad(Load):
    """A prescribed contact force F_c0 + dF(t) on the full head mass m_h."""

    force: Signal

    def input(self, t):
        f, fd = self.force(t)
        return _scalar(f), _scalar(fd)

    def contact_force(self, t, dyh, dyh_dot, F_c0, model, shift=0.0, shift_rate=0.0):
        return F_c0 + self.input(t)[0]


class WireLoad(Load):
    """One-sided, smoothed contact with a moving wire (loss-of-contact studies).

    The wire is a spring of stiffness `stiffness` (with `damping` while in contact) whose
    rest position moves by `wire(t)`; at static rest it is pressed in by F_c0 / stiffness.
    The contact can only push: F_c = max(k ramp(penetration) + c v step(penetration), 0)
    with the smoothed stop ramp and step.
    """

    wire: Signal
    stiffness: Array = eqx.field(converter=_f)  # N/m, contact (wire) stiffness
    damping: Array = eqx.field(converter=_f, default=0.0)  # N s/m, while in contact

    def input(self, t):
        w, wd = self.wire(t)
        return _scalar(w), _scalar(wd)

    def rest_penetration(self, F_c0, width):
        """The penetration at which the smoothed ramp carries F_c0 (> 0): k ramp(p0) = F_c0,
        so p0 = F_c0 / k - width^2 k / (4 F_c0); F_c0 / k alone would kick the rest state."""
        return rest_penetration(F_c0, self.stiffness, width)

    def penetration(self, t, dyh, F_c0, width):
        return dyh - self.input(t)[0] + self.rest_penetration(F_c0, width)

    def contact_force(self, t, dyh, dyh_dot, F_c0, model, shift=0.0, shift_rate=0.0):
        w, wd = self.input(t)
        width = model.smoothing.contact
        pen = dyh - (w + shift) + self.rest_penetration(F_c0, width)
        spring = self.stiffness * smooth_ramp(pen, width)
        damper = self.damping * (dyh_dot - wd - shift_rate) * smooth_step(pen, width)
        # The damper alone would pull while the head leaves the wire fast (tens of N at
        # 1 Hz, 10 cm with stops): a contact can only push.
        return jnp.maximum(spring + damper, 0.0)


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


def as_numpy(x) -> np.ndarray:
    return np.asarray(x, dtype=np.float64)
