"""The rig's vector field: its closed-form frame terms against the autodiff reference, and
its rest state."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pantojax as pj
from pantojax._frame import centripetal, generalized_inertia, inertia_terms

ANGLES = jnp.linspace(0.05, 1.45, 15)


@pytest.fixture(scope="module")
def model():
    return pj.load_config("bs129.yaml").model


@jax.jit
def _both(frame, th1):
    closed = jax.vmap(lambda t: jnp.stack(inertia_terms(frame, t)))(th1)
    ref = jax.vmap(lambda t: jnp.stack([generalized_inertia(frame, t), centripetal(frame, t)]))(th1)
    return closed, ref


def test_closed_form_inertia_matches_autodiff(model):
    closed, ref = (np.asarray(a) for a in _both(model.frame, ANGLES))
    np.testing.assert_allclose(closed[:, 0], ref[:, 0], rtol=1e-12)
    np.testing.assert_allclose(closed[:, 1], ref[:, 1], rtol=1e-10, atol=1e-10 * ref[:, 0].max())


def test_closed_form_parameter_gradients_match_autodiff(model):
    # Fits differentiate the vector field with respect to the frame's parameters.
    frame = model.frame

    def loss(fr, which):
        closed, ref = _both(fr, ANGLES)
        terms = closed if which == "closed" else ref
        return jnp.sum(terms[:, 0] ** 2) + jnp.sum(terms[:, 1] ** 2)

    g_closed = eqx.filter_jit(eqx.filter_grad(lambda f: loss(f, "closed")))(frame)
    g_ref = eqx.filter_jit(eqx.filter_grad(lambda f: loss(f, "ref")))(frame)
    for a, b in zip(jax.tree_util.tree_leaves(g_closed), jax.tree_util.tree_leaves(g_ref)):
        assert float(a) == pytest.approx(float(b), rel=1e-9, abs=1e-9)


def test_field_rates_vanish_at_rest(model):
    field = pj.make_field(model, pj.RamLoad(pj.Sine(0.0, 1.0)), 2.0)
    rate = jax.jit(lambda f, y: f(0.0, y, None))(field, field.rest_state())
    assert np.max(np.abs(np.asarray(rate["x"]))) < 1e-9
