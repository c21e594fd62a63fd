"""Frame dynamics from the Lagrangian, by autodiff: I(th1) th1'' + C(th1) th1'^2 = Q.

The scanned (A-23)-(A-26) are damaged, so the generalized inertia is built from the kinetic
energy, T = I(th1) th1'^2 / 2, with every velocity Jacobian taken by jax; Lagrange then
gives C = I'(th1) / 2. Gravity and the base spring come from one potential so that the
conservative part is exact (an energy test relies on this).
"""

import jax
import jax.numpy as jnp

from ._custom_types import ArrayLike
from ._geometry import base_spring_stretch, mass_positions, theta2
from ._params import Frame
from ._smooth import smooth_sign


def generalized_inertia(frame: Frame, th1: ArrayLike) -> ArrayLike:
    """I(th1), kg m^2: lower link about G, knuckle, upper link (c.o.m. and rotation) and
    the control bar, which moves only vertically."""
    jac = jax.jacfwd(lambda t: mass_positions(frame, t))(th1)
    dth2 = jax.grad(lambda t: theta2(frame, t))(th1)
    trans = (
        frame.m1 * jnp.sum(jac["m1"] ** 2)
        + frame.mk * jnp.sum(jac["mk"] ** 2)
        + frame.m2 * jnp.sum(jac["m2"] ** 2)
        + frame.mc * jnp.sum(jac["mc"] ** 2)
    )
    return frame.I1 + frame.I2 * dth2**2 + trans


def centripetal(frame: Frame, th1: ArrayLike) -> ArrayLike:
    """C(th1) = I'(th1) / 2, kg m^2/rad."""
    return 0.5 * jax.grad(lambda t: generalized_inertia(frame, t))(th1)


def inertia_terms(frame: Frame, th1: ArrayLike) -> tuple[ArrayLike, ArrayLike]:
    """(I, C) in closed form: what the vector field evaluates at every solver stage.

    The same I as `generalized_inertia` and C as `centripetal` (those stay the reference;
    tests compare them), written out by hand: their nested autodiff through arccos left the
    compiled vector field ~8x slower per evaluation and slower to compile (see
    benchmarks/README.md). With q1 = -th2', q1' = l1 (c1 s2 + s1 c2 q1) / (l2 s2^2); the
    upper link's c.o.m. moves at (vx, vy) th1' and the control bar at delta3 th1'.
    """
    l1, l2, r2 = frame.l1, frame.l2, frame.r2
    s1, c1 = jnp.sin(th1), jnp.cos(th1)
    th2 = theta2(frame, th1)
    s2, c2 = jnp.sin(th2), jnp.cos(th2)
    q = l1 * s1 / (l2 * s2)
    dq = l1 * (c1 * s2 + s1 * c2 * q) / (l2 * s2 * s2)
    d3 = l1 * c1 - l2 * c2 * q
    dd3 = -l1 * s1 - l2 * c2 * dq - l2 * s2 * q * q
    vx = -l1 * s1 + q * r2 * s2
    vy = l1 * c1 - q * r2 * c2
    dvx = -l1 * c1 + dq * r2 * s2 - q * q * r2 * c2
    dvy = -l1 * s1 - dq * r2 * c2 - q * q * r2 * s2
    inertia = (
        frame.I1
        + frame.m1 * frame.r1**2
        + frame.mk * l1**2
        + frame.I2 * q**2
        + frame.m2 * (vx**2 + vy**2)
        + frame.mc * d3**2
    )
    cent = frame.I2 * q * dq + frame.m2 * (vx * dvx + vy * dvy) + frame.mc * d3 * dd3
    return inertia, cent


def potential(frame: Frame, g: ArrayLike, th1: ArrayLike) -> ArrayLike:
    """Gravity on the four frame masses plus the base spring, J (zero of gravity at G).

    The spring's potential PRETEN s + Kb s^2 / 2 gives the torque F_b rb sin(th1 + theta0)
    of (A-2)-(A-3).
    """
    pos = mass_positions(frame, th1)
    grav = g * (
        frame.m1 * pos["m1"][1]
        + frame.mk * pos["mk"][1]
        + frame.m2 * pos["m2"][1]
        + frame.mc * pos["mc"][1]
    )
    s = base_spring_stretch(frame, th1)
    return grav + frame.preten * s + 0.5 * frame.Kb * s**2


def conservative_torque(frame: Frame, g: ArrayLike, th1: ArrayLike) -> ArrayLike:
    """-dV/dth1, N m: base-spring torque minus gravity torque."""
    return -jax.grad(lambda t: potential(frame, g, t))(th1)


def pivot_friction_torque(frame: Frame, th1dot: ArrayLike, width: ArrayLike) -> ArrayLike:
    """Viscous plus smoothed Coulomb torque at the base pivot, N m (opposes th1dot)."""
    return frame.Bb * th1dot + frame.Bbc * smooth_sign(th1dot, width)
