"""Frame dynamics by autodiff against Appendix A, where the scan left it undamaged.

The combined upper link + control bar of (A-7)-(A-10) is a rigid body, so its kinetic
energy is (m2 + mc) |v_cm'|^2 / 2 + I2' theta2_dot^2 / 2: an independent route to the
generalized inertia that the Lagrangian code (point masses, jax Jacobians) must agree with.
Everything on the numpy side is written out by hand from the printed formulas.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pantojax import load_config
from pantojax._frame import centripetal as _centripetal
from pantojax._frame import conservative_torque as _conservative_torque
from pantojax._frame import generalized_inertia as _generalized_inertia
from pantojax._geometry import mass_positions

ANGLES = [0.02, 0.25, 0.5, 0.8, 1.1, 1.4]

# Jitted once: op-by-op autodiff through the linkage compiles many small kernels.
generalized_inertia = jax.jit(_generalized_inertia)
centripetal = jax.jit(_centripetal)
conservative_torque = jax.jit(_conservative_torque)


@pytest.fixture(scope="module")
def model():
    return load_config("bs129.yaml").model


def _np(frame):
    return {k: float(getattr(frame, k)) for k in type(frame).__dataclass_fields__}


def appendix_a(f, th1):
    """The Appendix A lengths and inertias at theta1, in numpy."""
    l1, l2, r2, m2, mc = f["l1"], f["l2"], f["r2"], f["m2"], f["mc"]
    th2 = np.arccos(-(l1 * np.cos(th1) + f["offst"]) / l2)
    q1 = l1 * np.sin(th1) / (l2 * np.sin(th2))  # (A-20, first of the two so numbered)
    I_b = f["I1"] + f["m1"] * f["r1"] ** 2 + f["mk"] * l1**2
    r2p = (m2 * r2 + mc * l2) / (m2 + mc)
    r_o = mc * (l2 - r2) / (m2 + mc)
    I2p = f["I2"] + m2 * r_o**2 + mc * (l2 - r2p) ** 2
    d1 = (l2 - r2p) * np.sin(th2) * q1
    d2 = l1 * np.cos(th1) - r2p * np.cos(th2) * q1
    d3 = l1 * np.cos(th1) - l2 * np.cos(th2) * q1
    return dict(th2=th2, q1=q1, I_b=I_b, r2p=r2p, r_o=r_o, I2p=I2p, d1=d1, d2=d2, d3=d3)


def test_combined_centre_of_mass_a7_a8_a10(model):
    f = _np(model.frame)
    a = appendix_a(f, 0.5)
    m2, mc, r2, l2 = f["m2"], f["mc"], f["r2"], f["l2"]
    # r_o is the shift of the c.o.m. from m2's own when mc is added at E.
    assert a["r_o"] == pytest.approx(a["r2p"] - r2, rel=1e-12)
    # I2' is the parallel-axis inertia of the combined body about its c.o.m.
    direct = f["I2"] + m2 * (r2 - a["r2p"]) ** 2 + mc * (l2 - a["r2p"]) ** 2
    assert a["I2p"] == pytest.approx(direct, rel=1e-12)


@jax.jit
def _velocity_ratios(frame, th1):
    """d/dtheta1 of the combined (m2 + mc) c.o.m. position and of the control bar's."""

    def cm(t):
        p = mass_positions(frame, t)
        return (frame.m2 * p["m2"] + frame.mc * p["mc"]) / (frame.m2 + frame.mc)

    dx, dy = jax.jacfwd(cm)(th1)
    return dx, dy, jax.jacfwd(lambda t: mass_positions(frame, t)["mc"])(th1)


@pytest.mark.parametrize("th1", ANGLES)
def test_deltas_are_velocity_ratios_of_the_combined_centre_of_mass(model, th1):
    frame = model.frame
    a = appendix_a(_np(frame), th1)
    dx, dy, d_e = (np.asarray(v) for v in _velocity_ratios(frame, jnp.asarray(th1)))
    # delta2: vertical speed of the combined c.o.m. per unit theta1_dot.
    assert a["d2"] == pytest.approx(dy, rel=1e-10)
    # delta1: minus its horizontal speed (E does not move sideways).
    assert a["d1"] == pytest.approx(-dx, rel=1e-10, abs=1e-12)
    # delta3: the control bar's vertical speed.
    assert d_e[0] == pytest.approx(0.0, abs=1e-12)
    assert a["d3"] == pytest.approx(d_e[1], rel=1e-10)


@pytest.mark.parametrize("th1", ANGLES)
def test_generalized_inertia_rigid_body_form(model, th1):
    a = appendix_a(_np(model.frame), th1)
    m = float(model.frame.m2 + model.frame.mc)
    rigid = a["I_b"] + a["I2p"] * a["q1"] ** 2 + m * (a["d1"] ** 2 + a["d2"] ** 2)
    assert float(generalized_inertia(model.frame, th1)) == pytest.approx(rigid, rel=1e-10)


@pytest.mark.parametrize("th1", ANGLES)
def test_generalized_inertia_a25_as_printed(model, th1):
    # with the scan's delta11, delta12, delta22 read as delta1, delta2, delta2.
    f = _np(model.frame)
    a = appendix_a(f, th1)
    l1, r2, m2, mc = f["l1"], f["r2"], f["m2"], f["mc"]
    th2, q1, d1, d2 = a["th2"], a["q1"], a["d1"], a["d2"]
    printed = (
        a["I_b"]
        + a["I2p"] * q1**2
        + (m2 + mc) * (l1 * np.cos(th1) * d2 - a["r2p"] * np.cos(th2) * d2 * q1)
        + m2 * (l1 * np.sin(th1) * d1 - r2 * np.sin(th2) * d1 * q1)
    )
    assert float(generalized_inertia(model.frame, th1)) == pytest.approx(printed, rel=1e-10)


@pytest.mark.parametrize("th1", ANGLES)
def test_centripetal_is_half_the_inertia_slope(model, th1):
    frame = model.frame
    h = 1e-5
    fd = (
        float(generalized_inertia(frame, th1 + h)) - float(generalized_inertia(frame, th1 - h))
    ) / (2 * h)
    assert float(centripetal(frame, th1)) == pytest.approx(0.5 * fd, rel=1e-6, abs=1e-8)


@pytest.mark.parametrize("th1", ANGLES)
def test_conservative_torque_a6_a27(model, th1):
    f = _np(model.frame)
    a = appendix_a(f, th1)
    g = float(model.g)
    F_b = f["preten"] + f["Kb"] * f["rb"] * np.cos(th1 + f["theta0"])
    # without its friction terms, and the gravity term of.
    expected = (
        F_b * f["rb"] * np.sin(th1 + f["theta0"])
        - f["m1"] * g * f["r1"] * np.cos(th1)
        - f["mk"] * g * f["l1"] * np.cos(th1)
        - (f["m2"] + f["mc"]) * g * a["d2"]
    )
    got = float(conservative_torque(model.frame, model.g, th1))
    assert got == pytest.approx(expected, rel=1e-10, abs=1e-8)
