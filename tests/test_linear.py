"""The linearised 2-mass model (Appendix C) against Table 2.1 and closed forms."""

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest

from pantojax import load_config
from pantojax._frame import generalized_inertia
from pantojax._geometry import delta3, theta1_from_height
from pantojax._linear import frequency_response, linearise, state_space
from pantojax._static import uplift, uplift_slope
from pantojax._suspension import rest_deflection, spring_force

# Table 2.1, "effective values from nonlinear model", at 1.0 / 2.0 / 3.0 m.
TABLE = {
    1.0: {"M_F": 21.0, "K_F": -1.0, "B_F": 0.9},
    2.0: {"M_F": 22.5, "K_F": 17.0, "B_F": 1.1},
    3.0: {"M_F": 29.7, "K_F": 0.0, "B_F": 2.3},
}
HEIGHTS = list(TABLE)


@eqx.filter_jit
def _linearise(model, height, head="nominal"):
    # Jitted once for all heights (eager autodiff through the linkage is slow).
    return linearise(model, height, head=head)


@pytest.fixture(scope="module")
def thesis():
    """Table 3.1 as printed, PRETEN = 11 650 N (Table 2.1 was computed from it)."""
    model = load_config("bs129.yaml").model
    return eqx.tree_at(lambda m: m.frame.preten, model, jnp.asarray(11650.0))


@pytest.fixture(scope="module")
def lins(thesis):
    return {h: _linearise(thesis, jnp.asarray(h)) for h in HEIGHTS}


@pytest.mark.parametrize("h", HEIGHTS)
def test_table_2_1_frame_mass(lins, h):
    assert float(lins[h].M_F) == pytest.approx(TABLE[h]["M_F"], rel=0.02)


def test_section_2_6_frame_mass_at_2m(lins):
    # Sec. 2.6 quotes M_F = 22.77 kg at 2.0 m, more digits than Table 2.1's 22.5.
    assert float(lins[2.0].M_F) == pytest.approx(22.77, rel=0.005)


@pytest.mark.parametrize("h", HEIGHTS)
def test_table_2_1_frame_stiffness(lins, h):
    assert float(lins[h].K_F) == pytest.approx(TABLE[h]["K_F"], abs=1.5)


@pytest.mark.parametrize("h", HEIGHTS)
def test_table_2_1_frame_damping(lins, h):
    # B_F = B_b / delta3^2 exactly (C-15), and delta3 at 2.0 m is pinned by M_F matching
    # Sec. 2.6's 22.77 kg, so B_F(2 m) = 1.147 cannot move: it is 4 % from the table's
    # 1.1 but equal to it at the one decimal the table prints. Hence "rounds to the printed
    # value, or within 2 %".
    got, printed = float(lins[h].B_F), TABLE[h]["B_F"]
    assert round(got, 1) == printed or got == pytest.approx(printed, rel=0.02)


@pytest.mark.parametrize("h", HEIGHTS)
def test_head_parameters_nominal(lins, h):
    # (C-16)-(C-18): the head is linear from the outset.
    assert float(lins[h].K_H) == pytest.approx(9580.0, rel=1e-12)
    assert float(lins[h].B_H) == pytest.approx(300.0, rel=1e-12)
    assert float(lins[h].M_H) == pytest.approx(13.1, rel=1e-12)


@pytest.mark.parametrize("h", HEIGHTS)
def test_frame_stiffness_is_minus_uplift_slope(thesis, lins, h):
    assert float(lins[h].K_F) == pytest.approx(-float(uplift_slope(thesis, h)), rel=1e-9, abs=1e-9)
    e = 1e-6
    fd = (float(uplift(thesis, h + e)) - float(uplift(thesis, h - e))) / (2 * e)
    assert float(lins[h].K_F) == pytest.approx(-fd, abs=1e-4)


@pytest.mark.parametrize("h", HEIGHTS)
def test_frame_mass_c13_and_damping_c15(thesis, lins, h):
    frame = thesis.frame
    th1 = float(theta1_from_height(frame, h))
    # The generalized inertia written out by hand (rigid-body form, see test_frame.py).
    f = {k: float(getattr(frame, k)) for k in type(frame).__dataclass_fields__}
    l1, l2, m2, mc, r2 = f["l1"], f["l2"], f["m2"], f["mc"], f["r2"]
    th2 = np.arccos(-(l1 * np.cos(th1) + f["offst"]) / l2)
    q1 = l1 * np.sin(th1) / (l2 * np.sin(th2))
    r2p = (m2 * r2 + mc * l2) / (m2 + mc)
    I2p = f["I2"] + m2 * (r2p - r2) ** 2 + mc * (l2 - r2p) ** 2
    d1 = (l2 - r2p) * np.sin(th2) * q1
    d2 = l1 * np.cos(th1) - r2p * np.cos(th2) * q1
    d3 = l1 * np.cos(th1) - l2 * np.cos(th2) * q1
    I_b = f["I1"] + f["m1"] * f["r1"] ** 2 + f["mk"] * l1**2
    inertia = I_b + I2p * q1**2 + (m2 + mc) * (d1**2 + d2**2)
    assert float(generalized_inertia(frame, th1)) == pytest.approx(inertia, rel=1e-10)
    assert float(delta3(frame, th1)) == pytest.approx(d3, rel=1e-10)
    assert float(lins[h].M_F) == pytest.approx(inertia / d3**2, rel=1e-10)  # (C-13)
    assert float(lins[h].B_F) == pytest.approx(f["Bb"] / d3**2, rel=1e-10)  # (C-15)


@pytest.mark.parametrize("h", HEIGHTS)
def test_tangent_head_is_stop_law_slope_at_rest(thesis, lins, h):
    tan = _linearise(thesis, jnp.asarray(h), head="tangent")
    F_h = float(uplift(thesis, h)) + float(thesis.head.mh * thesis.g)
    z0 = rest_deflection(thesis.head, F_h)
    e = 1e-8
    slope = float(spring_force(thesis.head, z0 + e)) - float(spring_force(thesis.head, z0 - e))
    assert float(tan.K_H) == pytest.approx(-slope / (2 * e), rel=1e-5)
    # At rest the head sits in the transition, far stiffer than the break-away spring.
    assert float(tan.K_H) > 5 * 9580.0
    # The frame's own parameters do not depend on the head law.
    for name in ("M_F", "K_F", "B_F", "B_H", "M_H"):
        assert float(getattr(tan, name)) == pytest.approx(float(getattr(lins[h], name)))


def test_unknown_head_law(thesis):
    with pytest.raises(ValueError, match="head must be"):
        linearise(thesis, 2.0, head="stiff")


def _direct(lin, f_hz, Kf=None):
    """(y_F, y_H) per unit input from the 2x2 impedance of (2.5)-(2.6), solved in numpy."""
    MF, KF, BF = float(lin.M_F), float(lin.K_F), float(lin.B_F)
    MH, KH, BH = float(lin.M_H), float(lin.K_H), float(lin.B_H)
    s = 2j * np.pi * f_hz
    Z = np.array(
        [
            [MF * s**2 + (BF + BH) * s + KF + KH, -(BH * s + KH)],
            [-(BH * s + KH), MH * s**2 + BH * s + KH + (Kf or 0.0)],
        ]
    )
    rhs = np.array([0.0, -1.0]) if Kf is None else np.array([0.0, Kf])
    return np.linalg.solve(Z, rhs)


@pytest.mark.parametrize("Kf", [None, 60000.0])
def test_frequency_response_matches_direct_solve(lins, Kf):
    lin = lins[2.0]
    freqs = [0.1, 1.0, 3.7, 6.0, 12.0, 20.0]
    H = frequency_response(lin, freqs, Kf=Kf)
    assert H.shape == (len(freqs), 3)
    for row, f in zip(H, freqs):
        yF, yH = _direct(lin, f, Kf)
        np.testing.assert_allclose(row, [yF, yH, yH - yF], rtol=1e-10, atol=1e-15)


def test_rig_input_followed_at_low_frequency(lins):
    # With the ram driving the head through K_f, the frame follows the ram below the
    # resonances; exactly, y_F / y_ram -> K_f / (K_f + K_F (1 + K_f / K_H)) as f -> 0.
    Kf = 60000.0
    for h in HEIGHTS:
        lin = lins[h]
        ratio = frequency_response(lin, [1e-3], Kf=Kf)[0, 0]
        KF, KH = float(lin.K_F), float(lin.K_H)
        assert ratio.real == pytest.approx(Kf / (Kf + KF * (1 + Kf / KH)), rel=1e-6)
        assert abs(ratio - 1.0) < 5e-3


def test_state_space_shapes(lins):
    A, B, C, D = state_space(lins[2.0])
    assert A.shape == (4, 4) and B.shape == (4, 1) and C.shape == (3, 4) and D.shape == (3, 1)
    A, B, C, D = state_space(lins[2.0], Kf=6e4, cf=10.0)
    assert B.shape == (4, 2) and D.shape == (3, 2)
    # Free 2-mass system: damped, so every eigenvalue in the left half-plane except the
    # near-rigid frame mode when K_F < 0 (1 m); at 2 m all are stable.
    assert np.all(np.linalg.eigvals(state_space(lins[2.0])[0]).real < 0)
