"""Static uplift (2.3) / (B-3) and the PRETEN calibration of Sec. 3.3."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pantojax import load_config
from pantojax._static import calibrate_preten, static_suspension_force, uplift, uplift_slope


@pytest.fixture(scope="module")
def config():
    return load_config("bs129.yaml")


@pytest.fixture(scope="module")
def thesis(config):
    """The model with Table 3.1's PRETEN = 11 650 N, as written, uncalibrated."""
    return eqx.tree_at(lambda m: m.frame.preten, config.model, jnp.asarray(11650.0))


def _closed_forms(model, y_c):
    """(B-3) and (2.3) written out in numpy; theta1 from the constraint by a 1-D solve."""
    from scipy.optimize import brentq

    f = {k: float(getattr(model.frame, k)) for k in type(model.frame).__dataclass_fields__}
    l1, l2, off = f["l1"], f["l2"], f["offst"]
    m1, m2, mc, mk, r1, r2 = f["m1"], f["m2"], f["mc"], f["mk"], f["r1"], f["r2"]
    rb, th0, g, mh = f["rb"], f["theta0"], float(model.g), float(model.head.mh)

    def th2(t):
        return np.arccos(-(l1 * np.cos(t) + off) / l2)

    def height(t):
        return l1 * np.sin(t) + l2 * np.sin(th2(t))

    th1 = brentq(lambda t: height(t) - y_c, 0.0, 1.6, xtol=1e-15)
    t2 = th2(th1)
    q1 = l1 * np.sin(th1) / (l2 * np.sin(t2))
    r2p = (m2 * r2 + mc * l2) / (m2 + mc)
    d2 = l1 * np.cos(th1) - r2p * np.cos(t2) * q1
    d3 = l1 * np.cos(th1) - l2 * np.cos(t2) * q1
    F_b = f["preten"] + f["Kb"] * rb * np.cos(th1 + th0)  # (2.4) / (A-3)
    torque = F_b * rb * np.sin(th1 + th0)
    b3 = (
        torque - m1 * g * r1 * np.cos(th1) - mk * g * l1 * np.cos(th1) - (m2 + mc) * g * d2
    ) / d3 - mh * g
    # (2.3) as printed: m2 on its own c.o.m. (r2), the control bar's weight outside the
    # fraction (E moves with y_c, so its lever is delta3 and cancels), and the denominator
    # l1 cos th1 - l1 sin th1 cos th2 / sin th2, which is delta3.
    den = l1 * np.cos(th1) - l1 * np.sin(th1) * np.cos(t2) / np.sin(t2)
    eq23 = (
        (
            torque
            - (m1 * r1 + mk * l1) * g * np.cos(th1)
            - m2 * g * (l1 * np.cos(th1) - r2 * np.cos(t2) * q1)
        )
        / den
        - mc * g
        - mh * g
    )
    return b3, eq23


@eqx.filter_jit
def _curve(model, ys):
    return jax.vmap(lambda y: uplift(model, y))(ys)


def test_thesis_preten_gives_about_88_N(thesis):
    # Table 3.1's PRETEN = 11 650 N gives about 88 N at 2.0 m (87.74); the thesis's rig was
    # set to 90 N there, which needs about 11 700 N (next test).
    assert 87.0 < float(uplift(thesis, 2.0)) < 89.0


def test_calibration_gives_exactly_90_N(thesis, config):
    cal = calibrate_preten(thesis, 2.0, 90.0)
    assert float(uplift(cal, 2.0)) == pytest.approx(90.0, abs=1e-9)
    assert 11690.0 < float(cal.frame.preten) < 11710.0  # "about 11 700 N"
    # The shipped config asks for this calibration.
    assert float(uplift(config.model, config.height_m)) == pytest.approx(90.0, abs=1e-9)
    assert config.preten_written_N == 11650.0


@pytest.mark.parametrize("y_c", [0.3, 1.0, 2.0, 3.0, 3.5])
def test_uplift_matches_closed_forms(thesis, y_c):
    b3, eq23 = _closed_forms(thesis, y_c)
    assert b3 == pytest.approx(eq23, rel=1e-12)
    assert float(uplift(thesis, y_c)) == pytest.approx(b3, rel=1e-10)


def test_suspension_force_is_uplift_plus_head_weight(thesis):
    F_h = float(static_suspension_force(thesis, 2.0))
    assert F_h == pytest.approx(float(uplift(thesis, 2.0)) + 13.1 * 9.81, rel=1e-12)
    assert float(uplift(thesis, 2.0, head_mass=0.0)) == pytest.approx(F_h, rel=1e-12)


def test_nearly_flat_around_one_metre(config):
    # Sec. 3.3: "at a height of 1 meter ... the theory predicts an almost constant force".
    model = config.model
    ys = jnp.linspace(0.9, 1.1, 21)
    F = np.asarray(_curve(model, ys))
    assert np.ptp(F) < 0.25
    assert abs(float(uplift_slope(model, 1.0))) < 2.0
    # Elsewhere it is not: over the same span at 2.0 m the force changes several times more.
    F2 = np.asarray(_curve(model, ys + 1.0))
    assert np.ptp(F2) > 5 * np.ptp(F)


def test_uplift_slope_matches_central_difference(config):
    h = 1e-6
    for y in [0.5, 1.0, 2.0, 3.0]:
        fd = (float(uplift(config.model, y + h)) - float(uplift(config.model, y - h))) / (2 * h)
        assert float(uplift_slope(config.model, y)) == pytest.approx(fd, rel=1e-5, abs=1e-5)
