"""Linkage geometry (Appendix A): one frame coordinate, the lower-link angle theta1.

The base pivot G is the origin, x forward, y up. The knuckle D is at l1 (cos th1, sin th1);
the control bar E moves on the vertical line x = -offst, so the upper link's angle theta2
follows from the constraint (A-1).
"""

import jax.numpy as jnp

from ._custom_types import ArrayLike
from ._params import Frame


def theta2(frame: Frame, th1: ArrayLike) -> ArrayLike:
    """Upper-link angle (A-1): l1 cos th1 + l2 cos th2 = -offst."""
    return jnp.arccos(-(frame.l1 * jnp.cos(th1) + frame.offst) / frame.l2)


def q1(frame: Frame, th1: ArrayLike) -> ArrayLike:
    """-d theta2 / d theta1 = l1 sin th1 / (l2 sin th2)."""
    return frame.l1 * jnp.sin(th1) / (frame.l2 * jnp.sin(theta2(frame, th1)))


def control_bar_height(frame: Frame, th1: ArrayLike) -> ArrayLike:
    """y_c (A-30): height of the control bar above the base pivot, m."""
    return frame.l1 * jnp.sin(th1) + frame.l2 * jnp.sin(theta2(frame, th1))


def delta3(frame: Frame, th1: ArrayLike) -> ArrayLike:
    """d y_c / d theta1 (A-16), m/rad: the lever from frame rate to control-bar speed."""
    th2 = theta2(frame, th1)
    return frame.l1 * jnp.cos(th1) - frame.l2 * jnp.cos(th2) * q1(frame, th1)


def theta1_from_height(frame: Frame, y_c: ArrayLike) -> ArrayLike:
    """Inverse of `control_bar_height` on the working branch (knuckle forward of G).

    D lies on the circle of radius l1 about G and radius l2 about E = (-offst, y_c); the
    working branch is the intersection below the line GE.
    """
    d2 = frame.offst**2 + y_c**2
    phi = jnp.arctan2(y_c, -frame.offst)
    cos_a = (frame.l1**2 + d2 - frame.l2**2) / (2.0 * frame.l1 * jnp.sqrt(d2))
    return phi - jnp.arccos(cos_a)


def height_range(frame: Frame) -> tuple[float, float]:
    """The open interval of control-bar heights the linkage can reach, m.

    Lowest: the lower link flat on the roof (theta1 = 0). Highest: both links in line
    (delta3 -> 0, the singular, fully stretched frame).
    """
    lo = float(control_bar_height(frame, 0.0))
    reach = float(frame.l1 + frame.l2)
    hi = float(jnp.sqrt(reach**2 - frame.offst**2))
    return lo, hi


def mass_positions(frame: Frame, th1: ArrayLike) -> dict[str, ArrayLike]:
    """(x, y) of each lumped mass, m: lower-link c.o.m., knuckle, upper-link c.o.m., control
    bar. Used for kinetic and potential energy and for the sensors."""
    th2 = theta2(frame, th1)
    c1, s1 = jnp.cos(th1), jnp.sin(th1)
    knuckle = jnp.stack([frame.l1 * c1, frame.l1 * s1])
    return {
        "m1": jnp.stack([frame.r1 * c1, frame.r1 * s1]),
        "mk": knuckle,
        "m2": knuckle + frame.r2 * jnp.stack([jnp.cos(th2), jnp.sin(th2)]),
        "mc": jnp.stack([-frame.offst + 0.0 * th1, control_bar_height(frame, th1)]),
    }


def base_spring_stretch(frame: Frame, th1: ArrayLike) -> ArrayLike:
    """s = rb cos(th1 + theta0), m: base-spring extension beyond its pretensioned length
    (A-3: F_b = PRETEN + Kb s). Also what the base LVDT sees."""
    return frame.rb * jnp.cos(th1 + frame.theta0)
