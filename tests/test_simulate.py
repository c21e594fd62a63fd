"""The simulator (_simulate, _rig, _loads): rest, the linearised model, energy, break-away,
gradients through the solve, compilation counts and failure reports.

Compilations dominate this file's time, so tests share solver options and save-time shapes
wherever they can (the jit cache is keyed on them, on the load's type and on batch size).
"""

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import quad

import pantojax as pj
from pantojax import leaf_getter
from pantojax._frame import generalized_inertia, potential
from pantojax._loads import Signal
from pantojax._simulate import TRACE_COUNT, message

HEIGHT = 2.0
TIGHT = pj.SolverOptions(rtol=1e-10, atol=1e-12)
TS_3S = np.linspace(0.0, 3.0, 301)
# One save grid (and default options) for the rest runs, the sweeps and the failure
# reports: one compilation per load type and batch size.
GRID = dict(duration=1.0, sample_rate=200.0)


@pytest.fixture(scope="module")
def model():
    return pj.load_config("bs129.yaml").model


def _set(model, **values):
    """The model with config keys (head__K_h=...) replaced."""
    for key, v in values.items():
        model = eqx.tree_at(leaf_getter(key.replace("__", ".")), model, jnp.asarray(v, float))
    return model


def _zero(amplitude=0.0, frequency=1.0):
    return pj.Sine(amplitude, frequency)


# ---------------------------------------------------------------------------------------
# Rest


@pytest.mark.parametrize(
    "load",
    [
        pj.RamLoad(_zero()),
        pj.ForceLoad(_zero()),
        pj.WireLoad(_zero(), stiffness=1e5, damping=50.0),
    ],
    ids=["ram", "force", "wire"],
)
def test_rest_start_stays_at_rest(model, load):
    sim = pj.simulate(model, load, height=HEIGHT, **GRID)
    ch = sim.channels
    # A kick would show as micrometres; the solver's own drift at rest is below atol.
    for name in ("frame_m", "head_rel_m", "base_m", "head_m"):
        assert np.max(np.abs(ch[name])) < 1e-9, name
    assert np.max(np.abs(ch["accel_m_s2"])) < 1e-6
    # The load carries exactly the static contact force throughout: no transient kick.
    eq = pj.equilibrium(model, HEIGHT, load)
    # (the earlier WireLoad kick was 0.28 N; drift below atol on the stiff stops is ~1e-5 N)
    assert np.max(np.abs(ch["contact_force_N"] - float(eq.F_c))) < 1e-4
    assert np.max(np.abs(ch["suspension_force_N"] - float(eq.F_h))) < 1e-4


# ---------------------------------------------------------------------------------------
# Small motions: the linearised 2-mass model


def test_small_sine_matches_linearised_model(model):
    # Coulomb friction is out of the linear model; the head rests on the stop law's
    # transition, so small motions see its tangent, not K_h.
    m = _set(model, head__B_hc=0.0, frame__B_bc=0.0)
    # (jitted: eager autodiff of the model compiles every primitive and takes seconds)
    lin = eqx.filter_jit(pj.linearise)(m, HEIGHT, head="tangent", head_mass=m.rig.m_red)
    freqs = np.array([1.0, 4.0, 8.0, 15.0])
    amp = 1e-5
    H = pj.frequency_response(lin, freqs, Kf=m.rig.Kf, cf=m.rig.cf)
    w = 2 * np.pi * freqs

    # Start on the linear steady state so that the lightly damped frame mode (~6 Hz,
    # decay 0.4 1/s) is not excited; what is left is the nonlinear model's own answer.
    def build(f, h_frame, h_rel, wi):
        field = pj.make_field(m, pj.RamLoad(pj.Sine(amp, f)), HEIGHT)
        y0 = field.state_from_positions(
            amp * h_frame.imag, amp * h_rel.imag, amp * wi * h_frame.real, amp * wi * h_rel.real
        )
        return field, y0

    fields, y0 = eqx.filter_jit(eqx.filter_vmap(build))(
        jnp.asarray(freqs), jnp.asarray(H[:, 0]), jnp.asarray(H[:, 2]), jnp.asarray(w)
    )
    ts = np.linspace(0.0, 2.0, 2001)
    sim = pj.simulate_batch(fields, ts=ts, y0=y0, options=TIGHT)
    tail = ts > 1.0
    for i, f in enumerate(freqs):
        X = np.column_stack([np.sin(w[i] * ts[tail]), np.cos(w[i] * ts[tail])])
        for name, k in (("frame_m", 0), ("head_rel_m", 2)):
            (a, b), *_ = np.linalg.lstsq(X, np.asarray(sim.channels[name][i])[tail], rcond=None)
            ratio = (a + 1j * b) / amp / H[i, k]
            assert abs(ratio) == pytest.approx(1.0, abs=2e-3), (f, name)
            assert abs(np.angle(ratio)) < 2e-3, (f, name)
    # The thesis's "adequate to about 20 cm at 1 Hz" (Figs. 2.10-2.15) is a large-motion
    # comparison whose input the scan does not define; it belongs to the studies.


# ---------------------------------------------------------------------------------------
# Energy with dissipation off


def _suspension_potential(head, z):
    """U(z) = -integral_0^z F_h of (3.1), in closed form, region by region."""
    c = {k: float(v) for k, v in pj.stop_law_constants(head).items()}
    Kh, Ks, b, w = float(head.Kh), float(head.Khstf), float(head.brkwy), float(head.w)

    def region2(s):  # -integral_0^s (F02 - exp(B (x + z0))) dx
        return -c["F02"] * s + (np.exp(c["B"] * (s + c["z0"])) - np.exp(c["B"] * c["z0"])) / c["B"]

    z = np.asarray(z)
    zi = np.clip(z, 0.0, w)
    z1 = np.maximum(z, w)
    z3 = np.minimum(z, 0.0)
    region1 = c["F01"] * (z1 - w) - 0.5 * Ks * (z1**2 - w**2)
    return region2(zi) - (b * z3 - 0.5 * Kh * z3**2) - region1


def test_suspension_potential_is_minus_the_integral(model):
    head = model.head
    for z in (-3e-3, 0.4e-3, 2.5e-3):
        pts = [p for p in (0.0, float(head.w)) if min(0.0, z) < p < max(0.0, z)]
        ref = quad(lambda s: float(pj.spring_force(head, s)), 0.0, z, points=pts or None)[0]
        assert _suspension_potential(head, z) == pytest.approx(-ref, rel=1e-9)


def test_energy_conserved_without_dissipation(model):
    m = _set(
        model,
        frame__B_b=0.0,
        frame__B_bc=0.0,
        head__B_h=0.0,
        head__B_hc=0.0,
        head__B_imp=0.0,
        rig__c_f=0.0,
    )
    load = pj.ForceLoad(_zero())
    field = pj.make_field(m, load, HEIGHT)
    # Fast enough that the head crosses all three regions of the stop law.
    y0 = field.state_from_positions(0.0, 0.0, frame_rate=0.05, head_rel_rate=-0.15)
    sim = pj.simulate(m, load, height=HEIGHT, ts=TS_3S, y0=y0, options=TIGHT)
    th1, th1d, yh, yhd = np.asarray(sim.ys["x"]).T
    fr, mh, g = m.frame, float(m.head.mh), float(m.g)
    inertia = np.asarray(jax.jit(jax.vmap(lambda t: generalized_inertia(fr, t)))(th1))
    V = np.asarray(jax.jit(jax.vmap(lambda t: potential(fr, m.g, t)))(th1))
    z = yh - np.asarray(pj.control_bar_height(fr, th1))
    assert z.min() < 0.0 < float(m.head.w) < z.max()
    kinetic = 0.5 * inertia * th1d**2 + 0.5 * mh * yhd**2
    E = kinetic + V + mh * g * yh + float(field.eq.F_c) * yh + _suspension_potential(m.head, z)
    # Relative to the energy that moves about, not to the large constant potentials.
    assert np.max(np.abs(E - E[0])) < 1e-6 * kinetic[0]


# ---------------------------------------------------------------------------------------
# Break-away


class _Ramp(Signal):
    rate: jax.Array  # signal units per second

    def __call__(self, t):
        return self.rate * t, self.rate + 0.0 * t


class _FrameClamp(pj.Effect):
    """A stiff, damped spring holding the control bar at its rest height, so that a slowly
    growing contact force is carried by the head suspension alone (the frame by itself is a
    near-constant-force mechanism, K_F ~ 17 N/m, and would just sink)."""

    height: jax.Array
    stiffness: jax.Array
    damping: jax.Array

    def terms(self, model, kin, a, F_h, F_c):
        z = jnp.zeros(())
        force = self.stiffness * (kin.y_c - self.height) + self.damping * kin.y_c_dot
        torque = -force * kin.delta3
        return pj.EffectTerms(torque, z, z, z, z, jnp.zeros((0,)))


def test_break_away_when_suspension_force_passes_brkwy(model):
    m = _set(model, head__B_hc=0.0)  # Coulomb friction would shift the threshold by B_hc
    load = pj.ForceLoad(_Ramp(jnp.asarray(20.0)))  # +20 N/s: quasi-static for a 13 kg head
    clamp = _FrameClamp(jnp.asarray(HEIGHT), jnp.asarray(1e7), jnp.asarray(3e4))
    sim = pj.simulate(m, load, height=HEIGHT, ts=TS_3S, effects=(clamp,), options=TIGHT)
    eq = pj.equilibrium(m, HEIGHT, load)
    # After the ramp's start has rung out (the head on the stop law's tangent: ~16 Hz,
    # decaying at ~11 1/s).
    late = np.asarray(sim.ts) > 0.5
    z = np.asarray(sim.channels["head_rel_m"])[late] + float(eq.z)
    Fh = np.asarray(sim.channels["suspension_force_N"])[late]
    # Quasi-static: the suspension carries the head's weight plus the contact force (to the
    # head's inertia, a tenth of a newton where it softens onto K_h at break-away).
    Fc = np.asarray(sim.channels["contact_force_N"])[late]
    np.testing.assert_allclose(Fh, Fc + float(m.head.mh * m.g), atol=0.2)
    # The viscous B_h z' (z' ~ -2 mm/s past break-away) is part of F_h: allow 1 N for it.
    brkwy, w = float(m.head.brkwy), float(m.head.w)
    below, above = Fh < brkwy - 1.0, Fh > brkwy + 1.0
    assert below.any() and above.any()
    assert np.all((z[below] > 0.0) & (z[below] <= w))
    assert np.all(z[above] < 0.0)
    # Past break-away the head moves on the K_h spring: dz/dF_h = -1 / K_h.
    i, j = np.flatnonzero(above)[[0, -1]]
    slope = (z[j] - z[i]) / (Fh[j] - Fh[i])
    # (to 1 %, the lag of the viscous B_h z'; the stop law's tangent at rest is 14 K_h)
    assert slope == pytest.approx(-1.0 / float(m.head.Kh), rel=1e-2)


# ---------------------------------------------------------------------------------------
# Gradients through the solve

GRAD_KEYS = ("head.K_h", "head.B_h", "head.BRKWY", "rig.K_f", "rig.m_red")
GRAD_TS = np.linspace(0.0, 0.6, 301)
GRAD_LOAD = pj.RamLoad(pj.Sine(0.005, 6.0))  # breaks away within the window


@pytest.fixture(scope="module")
def grad_problem(model):
    getters = [leaf_getter(k) for k in GRAD_KEYS]
    logp0 = jnp.log(jnp.array([float(g(model)) for g in getters]))

    def traces(logp, options):
        m = model
        for get, v in zip(getters, logp):
            m = eqx.tree_at(get, m, jnp.exp(v))
        sim = pj.simulate(m, GRAD_LOAD, height=HEIGHT, ts=GRAD_TS, options=options, throw=False)
        return jnp.concatenate([sim.channels["frame_m"], sim.channels["head_rel_m"]])

    ref = traces(logp0 + jnp.array([0.1, -0.1, 0.05, -0.1, 0.1]), TIGHT)

    def residual(logp, options=TIGHT):
        return traces(logp, options) - ref

    def loss(logp):
        return jnp.sum(residual(logp) ** 2)

    return logp0, residual, loss


@pytest.mark.slow  # ~30 s: compiles the reverse pass through the solve
def test_grad_matches_central_differences(grad_problem):
    logp0, _, loss = grad_problem
    grad = np.asarray(jax.jit(jax.grad(loss))(logp0))
    f = jax.jit(loss)
    h = 1e-5
    fd = np.array([(f(logp0.at[i].add(h)) - f(logp0.at[i].add(-h))) / (2 * h) for i in range(5)])
    assert np.all(np.abs(grad) > 0)
    np.testing.assert_allclose(grad, fd, rtol=1e-3, atol=1e-3 * np.linalg.norm(fd))


@pytest.mark.slow  # ~30 s: compiles the forward-mode Jacobian and the reverse pass
def test_forward_mode_jacobian_matches_reverse_mode(grad_problem):
    logp0, residual, loss = grad_problem
    forward = pj.SolverOptions(rtol=TIGHT.rtol, atol=TIGHT.atol, adjoint="forward")
    J = jax.jit(jax.jacfwd(lambda p: residual(p, forward)))(logp0)
    r = residual(logp0)
    assert J.shape == (2 * GRAD_TS.size, len(GRAD_KEYS))
    assert np.all(np.isfinite(J))
    # Gauss-Newton's gradient 2 J^T r is the loss gradient (the two adjoints differentiate
    # the same discrete solve; they differ by a few 1e-6 relative).
    grad = jax.jit(jax.grad(loss))(logp0)
    np.testing.assert_allclose(2 * J.T @ r, grad, rtol=1e-5, atol=1e-6 * np.linalg.norm(grad))


@pytest.mark.slow  # ~30 s: two reverse passes through 2 s runs
def test_reverse_mode_through_a_batch_is_the_sum_of_single_runs(model):
    # A regression test: jax 0.6 differentiated lax.map of the solve wrongly (4 % here)
    # once a run took more steps than the adjoint keeps checkpoints (894 for max_steps
    # 400 000), so the runs are 2 s long (~3000 steps).
    freqs = [6.0, 20.0]
    ts = jnp.linspace(0.0, 2.0, 501)

    def batch_loss(kh, batch):
        m = _set(model, head__K_h=kh)
        fields = eqx.filter_vmap(lambda f: pj.make_field(m, pj.RamLoad(pj.Sine(0.005, f)), HEIGHT))(
            jnp.asarray(freqs)
        )
        sim = pj.simulate_batch(fields, ts=ts, options=pj.SolverOptions(batch=batch), throw=False)
        return jnp.sum(sim.channels["frame_m"] ** 2) + jnp.sum(sim.channels["head_rel_m"] ** 2)

    def single_loss(kh, f):
        sim = pj.simulate(_set(model, head__K_h=kh), pj.RamLoad(pj.Sine(0.005, f)),
                          height=HEIGHT, ts=ts, throw=False)  # fmt: skip
        return jnp.sum(sim.channels["frame_m"] ** 2) + jnp.sum(sim.channels["head_rel_m"] ** 2)

    kh = jnp.asarray(9580.0)
    mapped = jax.jit(jax.grad(lambda k: batch_loss(k, "map")))(kh)
    single = jax.jit(jax.grad(single_loss))
    total = sum(single(kh, f) for f in freqs)
    # (the step sequences differ by rounding, which moves the result by ~1e-3)
    assert float(mapped) == pytest.approx(float(total), rel=1e-2)


# ---------------------------------------------------------------------------------------
# Sweeps: compilation, parameters


def test_sweep_compiles_once_per_shape(model):
    kw = dict(height=HEIGHT, **GRID)
    n0 = TRACE_COUNT["solve"]
    pj.sweep(model, frequencies=[3.0, 7.0, 11.0], **kw)
    assert TRACE_COUNT["solve"] == n0 + 1
    pj.sweep(model, frequencies=[2.0, 5.0, 9.0], amplitudes=0.003, **kw)
    pj.sweep(model, frequencies=6.0, params={"head.K_h": [8000.0, 9000.0, 11000.0]}, **kw)
    assert TRACE_COUNT["solve"] == n0 + 1
    pj.sweep(model, frequencies=[3.0, 7.0], **kw)
    assert TRACE_COUNT["solve"] == n0 + 2


def test_a_solve_traces_the_vector_field_once(model, monkeypatch):
    """The vector field is one compiled function (`_simulate._vector_field`): tracing a
    solve traces the field once, not at each of the solver's uses of it (the stages, the
    first step's size, the dense output); before, it was traced three times per solve, most
    of a solve's tracing. The same field structure traced again is not traced at all."""
    from pantojax import _rig

    calls = []
    real = _rig.PantographField.__call__

    def counted(self, t, y, args):
        calls.append(1)
        return real(self, t, y, args)

    class FreshLoad(pj.RamLoad):  # a structure no other test has compiled
        pass

    monkeypatch.setattr(_rig.PantographField, "__call__", counted)
    ts = jnp.linspace(0.0, 0.2, 11)

    def solve(K_h):
        m = _set(model, head__K_h=K_h)
        field = pj.make_field(m, FreshLoad(pj.Sine(0.005, 3.0)), HEIGHT)
        y0 = field.rest_state()
        return pj.solve_states(field, y0, 0.0, 0.2, ts, pj.SolverOptions())[1]["x"]

    jax.make_jaxpr(solve)(9000.0)
    assert len(calls) == 1
    jax.make_jaxpr(solve)(9500.0)
    assert len(calls) == 1


def test_sweep_over_params_matches_separate_runs(model):
    kw = dict(height=HEIGHT, **GRID)
    values = [8000.0, 9000.0, 11000.0]
    sim = pj.sweep(model, frequencies=6.0, params={"head.K_h": values}, **kw)
    for i, v in enumerate(values):
        one = pj.simulate(_set(model, head__K_h=v), pj.RamLoad(pj.Sine(0.005, 6.0)), **kw)
        # Batched and single solves round differently, so the adaptive steps differ: they
        # agree to the solver's global error, which break-away and re-contact amplify to
        # ~1e-6 m (checked: 1e-11 m at rtol 1e-10), not to the last digit.
        for name, tol in (("frame_m", 3e-6), ("head_rel_m", 3e-6), ("contact_force_N", 0.2)):
            np.testing.assert_allclose(sim.channels[name][i], one.channels[name], atol=tol)
    assert not np.allclose(sim.channels["head_rel_m"][0], sim.channels["head_rel_m"][2])


def test_vmapped_and_mapped_batches_agree(model):
    kw = dict(height=HEIGHT, frequencies=[3.0, 7.0], **GRID)
    mapped = pj.sweep(model, options=pj.SolverOptions(batch="map"), **kw)
    vmapped = pj.sweep(model, options=pj.SolverOptions(batch="vmap"), **kw)
    for name in ("frame_m", "head_rel_m"):
        np.testing.assert_allclose(mapped.channels[name], vmapped.channels[name], atol=3e-6)
    with pytest.raises(ValueError, match="batch must be"):
        pj.sweep(model, options=pj.SolverOptions(batch="parallel"), **kw)


# ---------------------------------------------------------------------------------------
# Failures are reported, never returned silently


def test_max_steps_names_the_run(model):
    opts = pj.SolverOptions(max_steps=300)
    kw = dict(height=HEIGHT, **GRID, options=opts)
    with pytest.raises(pj.SimulationError, match=r"run 1 \(7 Hz, 5 mm\).*max_steps reached"):
        pj.sweep(model, frequencies=[3.0, 7.0], amplitudes=[0.0, 0.005], **kw)
    sim = pj.sweep(model, frequencies=[3.0, 7.0], amplitudes=[0.0, 0.005], throw=False, **kw)
    # At rest (zero amplitude) 300 steps are plenty; the 7 Hz run (~1000 steps) is cut short.
    assert list(np.asarray(sim.result == diffrax.RESULTS.successful)) == [True, False]
    assert list(np.asarray(sim.result == diffrax.RESULTS.max_steps_reached)) == [False, True]
    assert list(sim.ok()) == [True, False]
    assert message(sim, 1) == "max_steps reached"
    with pytest.raises(pj.SimulationError, match=r"f07 stopped: max_steps reached.*max_steps=300"):
        pj.simulate(model, pj.RamLoad(pj.Sine(0.005, 7.0)), name="f07", **kw)


def test_non_finite_parameter_is_reported(model):
    # A NaN parameter makes the controller reject every step until max_steps; the report
    # must say non-finite, not "raise max_steps". (max_steps=300 keeps the test quick and
    # shares the compilation above; at rest 300 steps are plenty.)
    opts = pj.SolverOptions(max_steps=300)
    kw = dict(height=HEIGHT, **GRID, options=opts)
    bad = {"head.K_h": [9000.0, np.nan]}
    with pytest.raises(pj.SimulationError, match=r"run 1 \(6 Hz, 0 mm\).*non-finite"):
        pj.sweep(model, frequencies=6.0, amplitudes=0.0, params=bad, **kw)
    sim = pj.sweep(model, frequencies=6.0, amplitudes=0.0, params=bad, throw=False, **kw)
    assert list(sim.ok()) == [True, False]
    assert message(sim, 1).startswith("non-finite")
