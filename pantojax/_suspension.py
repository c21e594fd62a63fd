"""The head suspension: precompressed spring on stops (Eq. 3.1, Fig. 3.4) plus damping.

Conventions, the ones under which (3.1) is continuous: z = y_h - y_c is the head's
displacement relative to the control bar, positive up, towards the stops; F_h is the
compressive force across the suspension (it pushes the head up and the control bar down).
The printed bounds "z > 0.1 mm" and "0.1 cm > z" both mean w = 1.0 mm, and the sign printed
for Region III is wrong (the one here keeps the slope of F_h continuous at z = 0).

    z < 0        (Region III, broken away)  F_h = BRKWY - K_h z
    0 <= z <= w  (Region II, transition)    F_h = F02 - exp(B (z + z0))
    z > w        (Region I, on the stops)   F_h = F01 - K_hstf z

The printed constants of (3.1) follow from (K_h, BRKWY, K_hstf, w) by asking F_h and its
slope to be continuous at both joins, so they are rebuilt here whenever K_h or BRKWY change.
"""

import jax.numpy as jnp

from ._custom_types import ArrayLike
from ._params import Head
from ._smooth import smooth_sign, smooth_step


def stop_law_constants(head: Head) -> dict[str, ArrayLike]:
    """B (1/m), z0 (m), F02 and F01 (N) of (3.1).

    B = ln(K_hstf / K_h) / w makes the slope run from -K_h to -K_hstf across Region II;
    z0 = ln(K_h / B) / B matches the slope at z = 0; F02 = BRKWY + K_h / B the force there;
    F01 = F02 - K_hstf / B + K_hstf w the force at z = w.
    """
    B = jnp.log(head.Khstf / head.Kh) / head.w
    z0 = jnp.log(head.Kh / B) / B
    F02 = head.brkwy + head.Kh / B
    F01 = F02 - head.Khstf / B + head.Khstf * head.w
    return {"B": B, "z0": z0, "F02": F02, "F01": F01}


def spring_force(head: Head, z: ArrayLike) -> ArrayLike:
    """Compressive spring force F_h(z) of (3.1), N; C1-continuous, decreasing in z."""
    c = stop_law_constants(head)
    # Each branch is evaluated on its own clipped argument so the unused exponential cannot
    # overflow and poison gradients through jnp.where. Not jnp.clip: its gradient is 1/2 at
    # the bounds, which would halve the slope exactly at z = 0 and z = w.
    zii = jnp.where(z < 0.0, 0.0, jnp.where(z > head.w, head.w, z))
    region3 = head.brkwy - head.Kh * z
    region2 = c["F02"] - jnp.exp(c["B"] * (zii + c["z0"]))
    region1 = c["F01"] - head.Khstf * z
    return jnp.where(z < 0.0, region3, jnp.where(z <= head.w, region2, region1))


def rest_deflection(head: Head, force: ArrayLike) -> ArrayLike:
    """The z at which the spring carries a static compressive `force` (inverse of
    `spring_force`), m."""
    c = stop_law_constants(head)
    f_w = c["F01"] - head.Khstf * head.w
    z3 = (head.brkwy - force) / head.Kh
    arg = jnp.clip(c["F02"] - force, 1e-300, None)
    z2 = jnp.log(arg) / c["B"] - c["z0"]
    z1 = (c["F01"] - force) / head.Khstf
    return jnp.where(force > head.brkwy, z3, jnp.where(force >= f_w, z2, z1))


def damping_force(
    head: Head, z: ArrayLike, zdot: ArrayLike, v_width: ArrayLike
) -> ArrayLike:
    """Damping across the suspension, N, acting against zdot (so subtracted from F_h).

    Viscous B_h everywhere; the extra impact-region damping B_imp of Fig. 3.5 while the
    head moves into the stops (z > 0, zdot > 0), blended over the transition width w and
    the velocity width; smoothed Coulomb friction B_hc.
    """
    on_stops = smooth_step(z, head.w) * smooth_step(zdot, v_width)
    viscous = (head.Bh + head.B_imp * on_stops) * zdot
    return viscous + head.Bhc * smooth_sign(zdot, v_width)


def suspension_force(
    head: Head, z: ArrayLike, zdot: ArrayLike, v_width: ArrayLike
) -> ArrayLike:
    """Total compressive force across the head suspension, N."""
    return spring_force(head, z) - damping_force(head, z, zdot, v_width)
