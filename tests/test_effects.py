"""fit.diagnose.effects: every candidate is exactly off at its off value (the same vector
field bit for bit, the same trajectories to solver precision) and has a finite, nonzero
first derivative of the sensor channels there (checked against central finite
differences)."""

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pantojax as pj
from fit._loss import _resolve
from fit.diagnose import effects as E
from pantojax import model_leaf
from pantojax._geometry import control_bar_height
from pantojax._static import static_suspension_force

HEIGHT = 2.0
GRID = (9.0, 14.0)
# A ram that makes the head break away and hit its stops within a second (so impact damping,
# head friction and the stop law all act), from rest.
LOAD = pj.RamLoad(pj.Sine(0.004, 7.0))
TS = np.arange(0.0, 0.8, 1 / 250.0)
TIGHT = pj.SolverOptions(rtol=1e-9, atol=1e-12, max_steps=200_000)
FWD = dataclasses.replace(TIGHT, adjoint="forward")


@pytest.fixture(scope="module")
def model():
    return pj.load_config("bs129.yaml").model


@pytest.fixture(scope="module")
def cands(model):
    return E.catalogue(model, height=HEIGHT, grid=GRID)


def test_catalogue_names_and_order(cands):
    assert tuple(c.name for c in cands) == E.NAMES
    for c in cands:
        a = c.amplitude
        assert a.lo < a.hi
        assert a.lo <= a.off < a.hi or (a.one_sided and a.off < a.lo)
    fitted = E.catalogue(pj.load_config("bs129.yaml").model, height=HEIGHT, grid=GRID,
                         fitted_keys=("head.B_hc",))
    assert "head_friction" not in [c.name for c in fitted]


def test_mode_grid():
    g = E.mode_grid(1.0, 20.0, 500.0)
    assert g[0] == 2.0 and g[-1] <= 32.0 and len(g) == 16
    assert np.allclose(np.diff(np.log(g)), np.log(1.2), atol=1e-3)
    assert E.mode_grid(5.0, 5.0, 20.0) == (3.5,)  # capped below a fifth of the sample rate


def _all_off(model, cands):
    """One base holding every candidate at its off value, and the leaves' keys and shapes."""
    effects, keys = [], []
    for c in cands:
        if c.is_model_leaf:
            keys.append((c.amplitude.key, (), c.amplitude.off))
        else:
            eff = c.bank()
            keys.append((c.amplitude.at(len(effects)), jnp.shape(_resolve(
                c.amplitude.at(len(effects)))((model, (*effects, eff)))), c.amplitude.off))
            effects.append(eff)
    return (model, tuple(effects)), keys


def test_vector_field_bitwise_off(model, cands):
    f0 = pj.make_field(model, LOAD, HEIGHT)
    y0 = f0.state_from_positions(0.0012, -0.0021, 0.031, -0.052)
    rng = np.random.default_rng(3)
    for c in cands:
        eff = c.bank()
        effs = () if eff is None else (eff,)
        f1 = pj.make_field(model, LOAD, HEIGHT, effs)
        y1 = f1.state_from_positions(0.0012, -0.0021, 0.031, -0.052)
        # whatever the effect's own states are, the pantograph's rates are unchanged
        y1 = {"x": y1["x"], "a": jnp.asarray(rng.normal(size=y1["a"].shape)) * 1e-3}
        for t in (0.0371,):
            d0, d1 = f0(t, y0, None)["x"], f1(t, y1, None)["x"]
            assert np.array_equal(np.asarray(d0), np.asarray(d1)), c.name


def _channels(base, ts=TS, options=TIGHT, throw=True):
    model, effects = base
    sim = pj.simulate(
        model, LOAD, height=HEIGHT, ts=ts, effects=effects, options=options, throw=throw
    )
    return jnp.stack([sim.channels["frame_m"], sim.channels["head_rel_m"]])


def test_trajectories_identical_off(model, cands):
    base, _ = _all_off(model, cands)
    ref = np.asarray(_channels((model, ())))
    got = np.asarray(_channels(base))
    assert np.abs(ref).max() > 1e-3  # the run moves (break-away: head_rel of mm)
    # the extra states only change the step-size controller's error norm
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-8)


@pytest.fixture(scope="module")
def derivatives(model, cands):
    base, keys = _all_off(model, cands)
    sizes = [int(np.prod(s)) if s else 1 for _, s, _ in keys]

    def out(theta):
        b, i = base, 0
        for (key, shape, off), n in zip(keys, sizes):
            b = eqx.tree_at(_resolve(key), b, off + jnp.reshape(theta[i : i + n], shape))
            i += n
        return _channels(b, options=FWD, throw=False)

    theta0 = jnp.zeros(sum(sizes))
    jac = np.asarray(jax.jit(jax.jacfwd(out))(theta0))  # (2, n, J)
    f = jax.jit(out)
    return jac, f, theta0, sizes


def test_first_derivative_finite_nonzero(cands, derivatives):
    jac, _, _, sizes = derivatives
    assert np.all(np.isfinite(jac))
    j = 0
    for c, n in zip(cands, sizes):
        for g in range(n):
            col = jac[..., j]
            assert np.abs(col).max() > 0, (c.name, g)
            j += 1


def test_first_derivative_matches_finite_differences(cands, derivatives):
    jac, f, theta0, sizes = derivatives
    steps = {
        "link_mode": 1e-3,
        "bar_flex": 1e-3,
        "head_mode": 1e-4,
        "stop_element": 1e-6,
        "impact_damping": 1.0,
        "head_friction": 0.01,
        "frame_friction": 0.01,
        "head_stiction": 0.01,
        "frame_stiction": 0.01,
        "ram_delay": 1e-5,
        "time_base": 1e-5,
        "sensor_lag_frame": 1e-4,
        "sensor_lag_head": 1e-4,
        "sensor_lag_both": 1e-4,
    }
    j = 0
    for c, n in zip(cands, sizes):
        h = steps[c.name]
        e = np.zeros(theta0.shape)
        e[j] = h
        if c.amplitude.one_sided:
            # only the physical side exists (a negative lag is no filter): second-order
            # one-sided differences
            f0, f1, f2 = (np.asarray(f(theta0 + k * e)) for k in (0, 1, 2))
            fd = (-3 * f0 + 4 * f1 - f2) / (2 * h)
        else:
            fd = (np.asarray(f(theta0 + e)) - np.asarray(f(theta0 - e))) / (2 * h)
        col = jac[..., j]
        scale = np.abs(col).max()
        assert np.abs(fd - col).max() < 0.05 * scale + 1e-7, c.name
        j += n


def test_head_stiction_sticks_where_the_smoothed_sign_creeps(model):
    """Friction larger than the forces across the suspension: the Dahl law holds the head on
    the frame (its relative motion stays within the bristle's range, 2 z0), while the
    model's smoothed sign at the same force is a viscous damper below its velocity width
    and lets it creep several times as far; friction smaller than those forces slides, and
    the bristle runs to its full deflection z0 (at the base pivot as well)."""
    no_friction = eqx.tree_at(lambda m: m.head.Bhc, model, 0.0)
    load = pj.RamLoad(pj.Sine(0.0015, 3.0))
    ts = np.arange(0.0, 1.6, 1e-3)
    late = ts > 0.6  # after the start from rest

    def relative(m, effects=()):
        sim = pj.simulate(m, load, height=HEIGHT, ts=ts, effects=effects)
        return np.asarray(sim.channels["head_rel_m"])[late], np.asarray(sim.ys["a"])[late]

    z0 = E.HeadStiction(1.0).z0_m
    stuck, bristle = relative(no_friction, (E.HeadStiction(60.0),))
    creeping, _ = relative(eqx.tree_at(lambda m: m.head.Bhc, no_friction, 60.0))
    assert np.abs(bristle).max() < z0 and np.ptp(stuck) < 2 * z0
    assert np.ptp(creeping) > 3 * np.ptp(stuck)
    sliding, bristle = relative(no_friction, (E.HeadStiction(5.0),))
    assert np.ptp(sliding) > 10 * z0
    assert abs(np.abs(bristle).max() / z0 - 1.0) < 1e-3
    # the pivot's law alike: the frame, driven through the suspension, slides
    sim = pj.simulate(model, load, height=HEIGHT, ts=ts, effects=(E.FrameStiction(5.0),))
    bristle, z0 = np.asarray(sim.ys["a"])[late], E.FrameStiction(1.0).z0_rad
    assert np.ptp(np.asarray(sim.ys["x"][:, 0])[late]) > 10 * z0
    assert abs(np.abs(bristle).max() / z0 - 1.0) < 3e-3


def test_stop_element_frees_stiffness_and_width(model, cands):
    stop = E.by_name(cands, "stop_element")
    assert stop.amplitude.key == "head.w" and stop.amplitude.off == float(model.head.w)
    (k,) = stop.extra
    # both in log space (positive bounds), exactly off at the config's values
    assert k.key == "head.K_hstf" and k.off == float(model_leaf(model, "head.K_hstf"))
    assert 0 < k.lo < k.off and k.hi >= 10 * k.off and 0 < stop.amplitude.lo < stop.amplitude.off


def test_modes_refit_their_damping_ratio(model, cands):
    """A mode is refitted with its damping ratio free (started at MODE_ZETA, in log space
    over the structural range), and the leaf is the effect's own field: a key that reached
    nothing would leave the ratio at its start and the refit none the wiser."""
    for name in ("link_mode", "head_mode", "bar_flex"):
        c = E.by_name(cands, name)
        f, zeta = c.extra[0], c.extra[-1]
        assert f.key == "effects[{i}].f_hz" and zeta.key == "effects[{i}].zeta"
        assert zeta.off == E.MODE_ZETA and zeta.lo <= 0.01 and zeta.hi >= 0.2
        assert not zeta.one_sided
        eff = c.make(0.5, 12.0)
        get = _resolve(zeta.at(0))
        assert float(get((model, (eff,)))) == E.MODE_ZETA
        damped = eqx.tree_at(lambda b: get(b), (model, (eff,)), 0.2)
        assert float(damped[1][0].zeta) == 0.2


def test_bar_flex_grid_reaches_a_fifth_of_the_rate(model):
    c = E.by_name(E.catalogue(model, height=HEIGHT, grid=GRID, rate_hz=250.0), "bar_flex")
    assert c.grid[:2] == GRID and 50.0 / 1.2 < c.grid[-1] <= 50.0
    assert c.extra[0].hi >= c.grid[-1] and c.amplitude.hi_is_physical


def test_bar_flex_is_the_bar_on_its_link_spring(model):
    """phi = 1: the bar obeys m (y_c'' + q'') = F_0 - F_b - k q - c q' with F_b the whole
    suspension force, k = m (2 pi f)^2 and c = 2 zeta m (2 pi f) (checked by finite
    differences of the simulated states), and the frame sensor reads the rigid point plus q."""
    m_b, f_b = 4.0, 40.0
    rate = 4000.0
    ts = np.arange(0.0, 0.6, 1 / rate)
    bar = E.BarFlex(1.0, f_b, m_b, height=HEIGHT)
    sim = pj.simulate(model, LOAD, height=HEIGHT, ts=ts, effects=(bar,), options=TIGHT)
    q, qd = (np.asarray(sim.ys["a"][:, i]) for i in (0, 1))
    F_b = np.asarray(sim.channels["suspension_force_N"])
    F0 = float(static_suspension_force(model, HEIGHT))
    w = 2 * np.pi * f_b
    y_c = np.asarray(control_bar_height(model.frame, np.asarray(sim.ys["x"][:, 0]))) - HEIGHT
    acc = np.gradient(np.gradient(y_c + q, ts), ts)
    lhs = m_b * acc
    rhs = F0 - F_b - m_b * w**2 * q - 2 * E.MODE_ZETA * m_b * w * qd
    inner = slice(10, -10)
    assert np.abs(F_b - F0).max() > 100.0 and np.abs(q).max() > 1e-5
    assert np.abs(lhs - rhs)[inner].max() < 0.02 * np.abs(rhs).max()
    np.testing.assert_allclose(np.asarray(sim.channels["frame_m"]), y_c + q, atol=1e-12)


def test_signed_and_physical_values(cands):
    ram = E.by_name(cands, "ram_delay").amplitude
    assert ram.physical(ram.off) == 0.0 and ram.lo < ram.off < ram.hi
    tb = E.by_name(cands, "time_base").amplitude
    assert tb.physical(1.0) == 0.0
    with pytest.raises(KeyError):
        E.by_name(cands, "air_drag")


def test_sensor_lag_is_the_first_order_lag():
    """Against the closed form of 1 / (1 + tau s) on a sine at 18 Hz sampled at 250 Hz:
    the steady-state gain 1 / sqrt(1 + (w tau)^2) and phase -atan(w tau). (The first-order
    form x - tau x' would be off by (w tau)^2 / sqrt(1 + (w tau)^2) = 11 % of the amplitude.)"""
    f, tau, rate = 18.0, 0.003, 250.0
    w = 2 * np.pi * f
    t = np.arange(0.0, 1.0, 1 / rate)
    x = np.sin(w * t)
    lag = E.SensorLag(tau_s=tau, channel="frame_m")
    y = lag.observe(None, {"frame_m": jnp.asarray(x)}, jnp.asarray(t)[:, None])["frame_m"]
    y = np.asarray(y)
    exact = np.sin(w * t - np.arctan(w * tau)) / np.sqrt(1 + (w * tau) ** 2)
    # started from the first-order steady state e_0 = -tau x'(0), the rest of the start
    # transient is gone after a few tau
    settled = t > 10 * tau
    assert np.abs(y - exact)[settled].max() < 0.01
    off = E.SensorLag(tau_s=0.0, channel="frame_m")
    y0 = off.observe(None, {"frame_m": jnp.asarray(x)}, jnp.asarray(t)[:, None])["frame_m"]
    assert np.array_equal(np.asarray(y0), x)


def test_score_groups_number_every_column_once_in_catalogue_order(model):
    from fit.diagnose.score import SCORE_GROUP, _groups

    grid = tuple(2.0 * 1.2**k for k in range(2 * SCORE_GROUP + 1))  # two chunks and one over
    cands = E.catalogue(model, height=HEIGHT, grid=grid, rate_hz=60.0)
    groups = _groups(cands)
    cols = [c for _, cs in groups for c in cs if c is not None]
    assert sorted(j for j, _ in cols) == list(range(len(cols)))  # each column once
    # the order of the single solve: candidates in catalogue order, grid values in order
    assert [(cand.name, g) for _, (cand, g) in sorted(cols, key=lambda jc: jc[0])] == [
        (c.name, g) for c in cands for g in (c.grid or (None,))
    ]
    plain, *banked = groups
    assert all(not c.grid and not c.own_solve for c in plain[0])
    alone = [g for g in banked if g[0][0].own_solve]
    assert [g[0][0].name for g in alone] == [c.name for c in cands if c.own_solve]
    assert all(len(cs) == 1 for _, cs in alone)  # a stiff state solved on its own
    for group, cs in (g for g in banked if not g[0][0].own_solve):
        (c,) = group  # one family a solve, every chunk of one shape
        assert len(c.grid) == len(cs) == SCORE_GROUP
        real = [x for x in cs if x is not None]
        assert tuple(g for _, (_, g) in real) == c.grid[: len(real)]
        assert all(g == c.grid[len(real) - 1] for g in c.grid[len(real):])  # padding repeats
