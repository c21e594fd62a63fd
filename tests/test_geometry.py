"""Linkage geometry (Appendix A): the constraint, its inverse and its derivatives."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pantojax import load_config
from pantojax._geometry import (
    control_bar_height,
    delta3,
    height_range,
    q1,
    theta1_from_height,
    theta2,
)


@pytest.fixture(scope="module")
def frame():
    return load_config("bs129.yaml").model.frame


def _working_heights(frame, n=60):
    lo, hi = height_range(frame)
    # Stay a little inside the open interval: at the top delta3 -> 0 and the inverse is
    # infinitely sensitive there.
    return np.linspace(lo + 1e-3, hi - 1e-3, n)


def test_theta1_from_height_inverts_control_bar_height(frame):
    ys = _working_heights(frame)
    th1 = jax.vmap(lambda y: theta1_from_height(frame, y))(jnp.asarray(ys))
    back = jax.vmap(lambda t: control_bar_height(frame, t))(th1)
    np.testing.assert_allclose(back, ys, rtol=0, atol=1e-10)
    # The working branch: the lower link above the roof (it passes a little beyond vertical
    # near full stretch, since E lies behind G), and height rising with theta1 all the way.
    assert np.all(np.asarray(th1) > -1e-12)
    assert np.all(np.asarray(th1) < np.arctan2(ys[-1], -float(frame.offst)) + 1e-9)
    assert np.all(np.diff(np.asarray(th1)) > 0)


def test_constraint_holds(frame):
    # the control bar E stays on the vertical line x = -offst.
    th1 = jnp.linspace(0.05, 1.2, 25)
    x_e = frame.l1 * jnp.cos(th1) + frame.l2 * jnp.cos(theta2(frame, th1))
    np.testing.assert_allclose(x_e, -float(frame.offst), rtol=0, atol=1e-12)


@pytest.mark.parametrize("th1", [0.05, 0.3, 0.6, 0.9, 1.2])
def test_delta3_is_the_gradient_of_height(frame, th1):
    auto = jax.grad(lambda t: control_bar_height(frame, t))(jnp.asarray(th1))
    assert float(delta3(frame, th1)) == pytest.approx(float(auto), rel=1e-12)
    # And as printed, written out in numpy.
    l1, l2 = float(frame.l1), float(frame.l2)
    th2 = float(theta2(frame, th1))
    printed = l1 * np.cos(th1) - l2 * np.cos(th2) * l1 * np.sin(th1) / (l2 * np.sin(th2))
    assert float(delta3(frame, th1)) == pytest.approx(printed, rel=1e-12)


@pytest.mark.parametrize("th1", [0.05, 0.3, 0.6, 0.9, 1.2])
def test_q1_is_minus_dtheta2_dtheta1(frame, th1):
    auto = jax.grad(lambda t: theta2(frame, t))(jnp.asarray(th1))
    assert float(q1(frame, th1)) == pytest.approx(-float(auto), rel=1e-12)


def test_height_range_endpoints(frame):
    lo, hi = height_range(frame)
    l1, l2, off = float(frame.l1), float(frame.l2), float(frame.offst)
    # Lowest: lower link flat (theta1 = 0), upper link reaching back to the symmetry line.
    assert lo == pytest.approx(np.sqrt(l2**2 - (l1 + off) ** 2), rel=1e-12)
    assert float(theta1_from_height(frame, lo)) == pytest.approx(0.0, abs=1e-7)
    # Highest: both links in line; delta3 vanishes there.
    assert hi == pytest.approx(np.sqrt((l1 + l2) ** 2 - off**2), rel=1e-12)
    th_top = theta1_from_height(frame, hi - 1e-9)
    assert abs(float(delta3(frame, th_top))) < 1e-3
    assert lo < 0.1 and 3.7 < hi < 3.8  # the BS129: about 0.08 m to 3.75 m
