"""The linearised 2-mass model (Appendix C, Fig. 2.6, Table 2.1), by autodiff.

The frame's equation is rewritten in the control-bar height y_c (C-1)-(C-4); its
generalized force, divided by delta3, is differentiated at equilibrium with respect to
(y_c, y_c', y_h, y_h'), which gives -(K_F + K_H), -(B_F + B_H), K_H and B_H; M_F is the
second derivative of the kinetic energy in y_c'. Coulomb friction is left out, as the
thesis does. The head law is either the thesis's nominal linear spring K_h (`head="nominal"`,
as in Table 2.1) or the tangent of the stop law at the rest deflection (`head="tangent"`,
what small motions about rest actually see: at 90 N the head rests on the transition).
"""

from typing import Literal

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._custom_types import Array, ArrayLike
from ._frame import conservative_torque, generalized_inertia
from ._geometry import delta3, theta1_from_height
from ._params import Pantograph
from ._static import static_suspension_force
from ._suspension import rest_deflection, spring_force


class LinearModel(eqx.Module):
    """Effective 2-mass parameters at one operating height (Eqs. 2.5-2.6)."""

    height_m: Array
    M_F: Array  # kg
    K_F: Array  # N/m
    B_F: Array  # N s/m
    M_H: Array  # kg
    K_H: Array  # N/m
    B_H: Array  # N s/m


def linearise(
    model: Pantograph,
    height_m: ArrayLike,
    *,
    head: Literal["nominal", "tangent"] = "nominal",
    head_mass: ArrayLike | None = None,
) -> LinearModel:
    """Linearise the nonlinear model about static equilibrium at control-bar height.

    Arguments:
        model: the pantograph.
        height_m: operating control-bar height y_c, m.
        head: "nominal" uses the break-away spring K_h (the thesis's 2-mass model);
            "tangent" uses the stop law's slope at the rest deflection.
        head_mass: the head mass, defaults to m_h (the rig uses its reduced mass).

    Returns:
        A `LinearModel`.
    """
    frame, hp = model.frame, model.head
    mh = hp.mh if head_mass is None else jnp.asarray(head_mass, dtype=jnp.float64)
    yc0 = jnp.asarray(height_m, dtype=jnp.float64)
    Fh0 = static_suspension_force(model, yc0)
    z0 = rest_deflection(hp, Fh0)

    def head_spring(z):
        if head == "nominal":
            return Fh0 - hp.Kh * (z - z0)
        if head == "tangent":
            return spring_force(hp, z)
        raise ValueError(f"head must be 'nominal' or 'tangent', got {head!r}")

    def frame_force(x):
        y_c, yd_c, y_h, yd_h = x
        th1 = theta1_from_height(frame, y_c)
        d3 = delta3(frame, th1)
        Fh = head_spring(y_h - y_c) - hp.Bh * (yd_h - yd_c)
        Q = conservative_torque(frame, model.g, th1) - frame.Bb * yd_c / d3 - Fh * d3
        return Q / d3

    def head_force(x):
        y_c, yd_c, y_h, yd_h = x
        return head_spring(y_h - y_c) - hp.Bh * (yd_h - yd_c)

    def kinetic(yd_c):
        th1 = theta1_from_height(frame, yc0)
        return 0.5 * generalized_inertia(frame, th1) * (yd_c / delta3(frame, th1)) ** 2

    x0 = jnp.stack([yc0, 0.0, yc0 + z0, 0.0])
    jf = jax.grad(frame_force)(x0)
    jh = jax.grad(head_force)(x0)
    K_H, B_H = jf[2], jf[3]
    return LinearModel(
        height_m=yc0,
        M_F=jax.grad(jax.grad(kinetic))(jnp.asarray(0.0)),
        K_F=-jf[0] - K_H,
        B_F=-jf[1] - B_H,
        M_H=mh,
        K_H=-jh[2],
        B_H=-jh[3],
    )


def state_space(lin: LinearModel, *, Kf: ArrayLike | None = None, cf: ArrayLike = 0.0):
    """State-space matrices of the 2-mass model, state (y_F, y_F', y_H, y_H').

    With `Kf=None` the input is the contact force change dF_c (N, pressing down on the head);
    with a head-flex spring `Kf` (and damping `cf`) the input is the ram displacement (m),
    the test rig of Sec. 3.5, with dF_c = Kf (y_H - y_ram) + cf (y_H' - y_ram').
    The outputs are y_F, y_H and the relative head motion y_H - y_F.

    Returns:
        (A, B, C, D) as numpy arrays; for the ram input B and D are complex-free functions
        of the input and its rate, given as B = [B_pos, B_rate] stacked column-wise.
    """
    MF, KF, BF = float(lin.M_F), float(lin.K_F), float(lin.B_F)
    MH, KH, BH = float(lin.M_H), float(lin.K_H), float(lin.B_H)
    A = np.array(
        [
            [0.0, 1.0, 0.0, 0.0],
            [-(KF + KH) / MF, -(BF + BH) / MF, KH / MF, BH / MF],
            [0.0, 0.0, 0.0, 1.0],
            [KH / MH, BH / MH, -KH / MH, -BH / MH],
        ]
    )
    C = np.array([[1.0, 0, 0, 0], [0, 0, 1.0, 0], [-1.0, 0, 1.0, 0]])
    if Kf is None:
        B = np.array([[0.0], [0.0], [0.0], [-1.0 / MH]])
    else:
        Kf, cf = float(Kf), float(cf)
        A[3, 2] -= Kf / MH
        A[3, 3] -= cf / MH
        B = np.array([[0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [Kf / MH, cf / MH]])
    D = np.zeros((3, B.shape[1]))
    return A, B, C, D


def frequency_response(
    lin: LinearModel, freqs_hz: ArrayLike, *, Kf: ArrayLike | None = None, cf: ArrayLike = 0.0
) -> np.ndarray:
    """Complex response of (y_F, y_H, y_H - y_F) per unit input at each frequency.

    Input as in `state_space`: contact force (m/N) or, with `Kf`, ram displacement (m/m).

    Returns:
        Array of shape (len(freqs_hz), 3), complex.
    """
    A, B, C, _ = state_space(lin, Kf=Kf, cf=cf)
    out = []
    for f in np.atleast_1d(np.asarray(freqs_hz, dtype=float)):
        s = 2j * np.pi * f
        u = B[:, :1] if B.shape[1] == 1 else B[:, :1] + s * B[:, 1:2]
        x = np.linalg.solve(s * np.eye(4) - A, u)
        out.append((C @ x)[:, 0])
    return np.array(out)


@eqx.filter_jit
def linear_curve(model, heights, head="nominal"):
    """The `LinearModel` at each height, leaves batched: one compiled, vmapped evaluation."""
    return jax.vmap(lambda y: linearise(model, y, head=head))(heights)
