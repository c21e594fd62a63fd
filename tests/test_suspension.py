"""The head-suspension stop law (3.1): printed constants, continuity, inverse, gradients."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pantojax import load_config
from pantojax._suspension import (
    damping_force,
    rest_deflection,
    spring_force,
    stop_law_constants,
    suspension_force,
)


@pytest.fixture(scope="module")
def head():
    return load_config("bs129.yaml").model.head


def _slope(head, z):
    return float(jax.grad(lambda x: spring_force(head, x))(jnp.asarray(z, dtype=float)))


def test_printed_constants(head):
    # (3.1) prints B = 3038.6, z0 = 0.000378, F02 = 263.15, F01 = 397.33; they are derived
    # from K_h, K_hstf, w and BRKWY, and must come out to the printed digits.
    c = {k: float(v) for k, v in stop_law_constants(head).items()}
    assert round(c["B"], 1) == 3038.6
    assert round(c["z0"], 6) == 0.000378
    assert round(c["F02"], 2) == 263.15
    assert round(c["F01"], 2) == 397.33


@pytest.mark.parametrize("join", ["zero", "w"])
def test_force_and_slope_continuous_at_joins(head, join):
    z_j = 0.0 if join == "zero" else float(head.w)
    eps = 1e-9
    left, right = float(spring_force(head, z_j - eps)), float(spring_force(head, z_j + eps))
    # The two sides differ only by the slope times 2 eps (200 kN/m at z = w).
    assert left == pytest.approx(right, abs=2.1 * eps * float(head.Khstf))
    # Slopes from either side, and exactly at the join (which side the join belongs to
    # must not matter: the halved slope of a clip at its bound once did).
    s_l, s_r, s_0 = _slope(head, z_j - eps), _slope(head, z_j + eps), _slope(head, z_j)
    assert s_l == pytest.approx(s_r, rel=1e-4)
    assert s_0 == pytest.approx(s_l, rel=1e-4)
    expected = -float(head.Kh) if join == "zero" else -float(head.Khstf)
    assert s_0 == pytest.approx(expected, rel=1e-4)


def test_regions(head):
    # Region III is the break-away spring BRKWY - K_h z, Region I the stops' stiffness.
    assert float(spring_force(head, 0.0)) == pytest.approx(float(head.brkwy), rel=1e-12)
    assert _slope(head, -0.01) == pytest.approx(-float(head.Kh), rel=1e-12)
    assert _slope(head, 0.01) == pytest.approx(-float(head.Khstf), rel=1e-12)
    z = np.linspace(-0.02, 0.02, 401)
    F = np.asarray(spring_force(head, jnp.asarray(z)))
    assert np.all(np.diff(F) < 0)  # decreasing everywhere


@pytest.mark.parametrize("z", [-0.03, -1e-4, 0.0, 2e-4, 5e-4, 9.9e-4, 1e-3, 2e-3, 0.05])
def test_rest_deflection_inverts_spring_force(head, z):
    F = spring_force(head, z)
    assert float(rest_deflection(head, F)) == pytest.approx(z, abs=1e-12)


@pytest.mark.parametrize("z", [-0.2, -0.05, -1e-3, 0.0, 5e-4, 1e-3, 0.01, 0.05, 0.5])
def test_gradients_finite_everywhere(head, z):
    # Far into Region I the unused exponential of Region II would overflow if it saw z.
    g_z = jax.grad(lambda x: spring_force(head, x))(jnp.asarray(z))
    g_head = jax.grad(lambda h: spring_force(h, z))(head)
    g_total = jax.grad(lambda x: suspension_force(head, x, 0.01, 0.005))(jnp.asarray(z))
    for leaf in jax.tree_util.tree_leaves((g_z, g_head, g_total)):
        assert np.all(np.isfinite(np.asarray(leaf)))


def test_gradient_matches_central_difference(head):
    for z in [-5e-3, 3e-4, 7e-4, 4e-3]:
        h = 1e-8
        fd = (float(spring_force(head, z + h)) - float(spring_force(head, z - h))) / (2 * h)
        assert _slope(head, z) == pytest.approx(fd, rel=1e-5)


def test_damping_opposes_relative_velocity(head):
    for zdot in [-0.5, -0.01, 0.01, 0.5]:
        assert np.sign(float(damping_force(head, -1e-3, zdot, 0.005))) == np.sign(zdot)


def test_head_rests_in_the_transition_under_90_N(head):
    # 90 N contact plus the head's weight is carried with the head in Region II, a little
    # under 1 mm from the stop contact at z = w: the "slight separation" the thesis says the
    # model predicts at low frequency (and why it proposes a true stop element).
    F = 90.0 + float(head.mh) * 9.81
    z = float(rest_deflection(head, F))
    assert 0.0 < z < float(head.w)
    assert 0.0 < float(head.w) - z < 1e-3
