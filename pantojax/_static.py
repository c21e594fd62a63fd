"""Static force-deflection model (Eq. 2.3 / B-3) and the PRETEN calibration (Sec. 3.3).

With every rate zero, the frame equation Q = 0 fixes the compressive force the head
suspension must carry, F_h = (-dV/dth1) / delta3, and the head's balance gives the load on
top of the pantograph that holds it at y_c, F_c = F_h - m_h g: the uplift.
"""

import equinox as eqx
import jax
import jax.numpy as jnp

from ._custom_types import ArrayLike
from ._frame import conservative_torque
from ._geometry import delta3, theta1_from_height
from ._params import Pantograph


def static_suspension_force(model: Pantograph, y_c: ArrayLike) -> ArrayLike:
    """Compressive head-suspension force that holds the frame still at height y_c, N."""
    th1 = theta1_from_height(model.frame, y_c)
    return conservative_torque(model.frame, model.g, th1) / delta3(model.frame, th1)


def uplift(model: Pantograph, y_c: ArrayLike, head_mass: ArrayLike | None = None) -> ArrayLike:
    """Static uplift F_c(y_c), N: the load that holds the pantograph at control-bar height
    y_c (Fig. 3.7). `head_mass` defaults to the model's m_h."""
    mh = model.head.mh if head_mass is None else head_mass
    return static_suspension_force(model, y_c) - mh * model.g


def uplift_slope(model: Pantograph, y_c: ArrayLike) -> ArrayLike:
    """dF_c / dy_c, N/m (minus the linear model's frame stiffness K_F)."""
    return jax.grad(lambda y: uplift(model, y))(jnp.asarray(y_c, dtype=jnp.float64))


def calibrate_preten(model: Pantograph, height_m: float, uplift_N: float) -> Pantograph:
    """The model with PRETEN set so that the uplift at `height_m` is exactly `uplift_N`.

    The uplift is affine in PRETEN (the pretension enters only as the torque
    PRETEN rb sin(th1 + theta0)), so two evaluations give the exact answer.
    """

    def at(p):
        return uplift(eqx.tree_at(lambda m: m.frame.preten, model, jnp.asarray(p)), height_m)

    p0 = model.frame.preten
    f0, f1 = at(p0), at(p0 + 1.0)
    p = p0 + (uplift_N - f0) / (f1 - f0)
    return eqx.tree_at(lambda m: m.frame.preten, model, jnp.asarray(p, dtype=jnp.float64))


@eqx.filter_jit
def uplift_curve(model, heights):
    """F_c at each height, N: one compiled, vmapped evaluation."""
    return jax.vmap(lambda y: uplift(model, y))(heights)
