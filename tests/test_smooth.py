"""Smoothed sign, step and ramp: limits, error bounds and derivatives."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from pantojax._smooth import smooth_ramp, smooth_sign, smooth_step

SHARP = {
    smooth_sign: np.sign,
    smooth_step: lambda x: (x > 0).astype(float),
    smooth_ramp: lambda x: np.maximum(x, 0.0),
}
# Documented error bounds away from the origin: width (sign, step), width / 2 (ramp).
BOUND = {smooth_sign: 1.0, smooth_step: 1.0, smooth_ramp: 0.5}
FUNCS = list(SHARP)


@pytest.mark.parametrize("fn", FUNCS, ids=lambda f: f.__name__)
def test_converges_to_sharp_form(fn):
    # Away from the origin (|x| >= d = 0.1) the error is at most the width, shrinking with it.
    # (Exactly: sign and step err by at most w^2 / (2 d^2) there, which is <= w once
    # w <= 2 d^2; the ramp errs by at most w / 2 everywhere.)
    d = 0.1
    x = np.concatenate([np.linspace(-2.0, -d, 200), np.linspace(d, 2.0, 200)])
    errors = []
    for width in [1e-2, 1e-3, 1e-4, 1e-5]:
        err = np.max(np.abs(np.asarray(fn(jnp.asarray(x), width)) - SHARP[fn](x)))
        assert err <= BOUND[fn] * width
        if fn is not smooth_ramp:
            assert err <= BOUND[fn] * width**2 / (2 * d**2) * (1 + 1e-9)
        errors.append(err)
    assert all(b < a for a, b in zip(errors, errors[1:]))


def test_ramp_error_bound_holds_everywhere():
    x = np.linspace(-1.0, 1.0, 2001)
    for width in [1e-1, 1e-2, 1e-3]:
        err = np.asarray(smooth_ramp(jnp.asarray(x), width)) - np.maximum(x, 0.0)
        assert np.all(err > 0) and np.max(err) <= width / 2 * (1 + 1e-12)


@pytest.mark.parametrize("fn", FUNCS, ids=lambda f: f.__name__)
def test_values_at_origin(fn):
    w = 0.01
    expected = {smooth_sign: 0.0, smooth_step: 0.5, smooth_ramp: w / 2}[fn]
    assert float(fn(0.0, w)) == pytest.approx(expected, abs=1e-15)


@pytest.mark.parametrize("fn", FUNCS, ids=lambda f: f.__name__)
@pytest.mark.parametrize("x", [0.0, -0.003, 0.02, -5.0, 40.0])
def test_gradient_finite_and_matches_central_difference(fn, x):
    w = 0.01
    g = float(jax.grad(fn)(jnp.asarray(x), w))
    assert np.isfinite(g)
    h = 1e-7
    fd = (float(fn(x + h, w)) - float(fn(x - h, w))) / (2 * h)
    assert g == pytest.approx(fd, rel=1e-6, abs=1e-9)
    # Tails are algebraic: the slope never underflows to an exact zero (ramp: to one).
    if fn is not smooth_ramp:
        assert g > 0


def test_slopes_at_origin():
    w = 0.01
    assert float(jax.grad(smooth_sign)(0.0, w)) == pytest.approx(1 / w)
    assert float(jax.grad(smooth_step)(0.0, w)) == pytest.approx(0.5 / w)
    # The ramp's derivative is the smoothed step.
    x = jnp.linspace(-0.05, 0.05, 11)
    np.testing.assert_allclose(
        jax.vmap(jax.grad(smooth_ramp), in_axes=(0, None))(x, w), smooth_step(x, w), rtol=1e-12
    )


@pytest.mark.parametrize("fn", FUNCS, ids=lambda f: f.__name__)
@pytest.mark.parametrize("x", [0.0, 0.4, -3.0])
def test_check_grads(fn, x):
    # Both arguments, forward and reverse mode, to second order. The functions depend on
    # x / width only (ramp: times width), so a unit width checks every scale, and keeps
    # check_grads' fixed finite-difference step well resolved.
    check_grads(fn, (jnp.asarray(x), jnp.asarray(1.0)), order=2, modes=["fwd", "rev"])
