"""Frozen parameter Modules of the BS129 model (Table 3.1 of the thesis and the test rig).

Every physical constant is a float64 array leaf so that fits, sweeps and sensitivities can
differentiate or vmap over any of them; names follow the thesis.
"""

import equinox as eqx
import jax.numpy as jnp

from ._custom_types import Array


def as_float64(x) -> Array:
    """`x` as a float64 JAX array: the converter of every parameter leaf, so that a leaf
    set from a Python number, a list or a numpy value is always a differentiable array."""
    return jnp.asarray(x, dtype=jnp.float64)


_f = as_float64  # the short converter name the field declarations below use


class Frame(eqx.Module):
    """The frame linkage and its base suspension (Table 3.1)."""

    l1: Array = eqx.field(converter=_f)  # m, lower link length
    l2: Array = eqx.field(converter=_f)  # m, upper link length
    r1: Array = eqx.field(converter=_f)  # m, base pivot to lower-link centre of mass
    r2: Array = eqx.field(converter=_f)  # m, knuckle to upper-link centre of mass
    rb: Array = eqx.field(converter=_f)  # m, base-spring moment arm
    offst: Array = eqx.field(converter=_f)  # m, base pivot to the control bar's vertical line
    theta0: Array = eqx.field(converter=_f)  # rad, moment arm to lower-link centreline
    m1: Array = eqx.field(converter=_f)  # kg, lower link
    m2: Array = eqx.field(converter=_f)  # kg, upper link
    mc: Array = eqx.field(converter=_f)  # kg, control bar (at the top of the upper link)
    mk: Array = eqx.field(converter=_f)  # kg, knuckle (at the end of the lower link)
    I1: Array = eqx.field(converter=_f)  # kg m^2, lower link about its centre of mass
    I2: Array = eqx.field(converter=_f)  # kg m^2, upper link about its centre of mass
    Kb: Array = eqx.field(converter=_f)  # N/m, base spring rate
    Bb: Array = eqx.field(converter=_f)  # N m s/rad, base-pivot viscous damping
    Bbc: Array = eqx.field(converter=_f)  # N m, base-pivot Coulomb friction
    preten: Array = eqx.field(converter=_f)  # N, base-spring pretension (arm vertical)


class Head(eqx.Module):
    """The head mass and its precompressed, stopped suspension (Sec. 3.1, Eq. 3.1)."""

    mh: Array = eqx.field(converter=_f)  # kg, head mass
    Kh: Array = eqx.field(converter=_f)  # N/m, suspension spring (break-away region)
    Bh: Array = eqx.field(converter=_f)  # N s/m, suspension viscous damping
    Bhc: Array = eqx.field(converter=_f)  # N, suspension Coulomb friction
    brkwy: Array = eqx.field(converter=_f)  # N, precompression (break-away force)
    Khstf: Array = eqx.field(converter=_f)  # N/m, stiffness on the stops (Region I)
    w: Array = eqx.field(converter=_f)  # m, width of the transition region II
    B_imp: Array = eqx.field(converter=_f)  # N s/m, extra damping moving into the stops


class Rig(eqx.Module):
    """The test rig of Sec. 3.5: the ram drives the head centre through the head structure."""

    Kf: Array = eqx.field(converter=_f)  # N/m, head-flex spring between ram and head mass
    cf: Array = eqx.field(converter=_f)  # N s/m, damping in parallel with Kf
    m_red: Array = eqx.field(converter=_f)  # kg, reduced head mass seen by the ram


class Smoothing(eqx.Module):
    """Widths of the smoothed sign and stop functions (sharpness = 1 / width)."""

    head_velocity: Array = eqx.field(converter=_f)  # m/s, Coulomb sign width, head
    frame_rate: Array = eqx.field(converter=_f)  # rad/s, Coulomb sign width, base pivot
    contact: Array = eqx.field(converter=_f)  # m, one-sided contact ramp width


class Pantograph(eqx.Module):
    """The whole model: frame, head, test rig, smoothing and gravity."""

    frame: Frame
    head: Head
    rig: Rig
    smoothing: Smoothing
    g: Array = eqx.field(converter=_f)  # m/s^2
