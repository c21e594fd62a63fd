"""A plain-numpy port of the rig vector field (frame + head + RamLoad, ideal sine ram), for
the baselines: scipy.integrate.solve_ivp and a numba-compiled Dormand-Prince 5(4) loop.

Same physics as `pantojax._rig.PantographField` with a `RamLoad(Sine(...))` and no effects:
the frame's inertia and its derivative are written in closed form (the JAX model gets them by
autodiff; `check_against_jax` compares the two), the stop law (3.1), smoothed Coulomb
friction and the head-flex spring to the ram. Scalars and `math` only, so that numba can
compile the very same function.

The parameter vector `p` is a float64 array laid out by `P_NAMES`.
"""

import math

import numpy as np

P_NAMES = (
    # frame
    "l1", "l2", "r1", "r2", "rb", "offst", "theta0", "m1", "m2", "mc", "mk", "I1", "I2",
    "Kb", "Bb", "Bbc", "preten",
    # head and stop law (derived constants of (3.1) included)
    "Kh", "Bh", "Bhc", "brkwy", "Khstf", "w", "B_imp", "B", "z0", "F02", "F01",
    # rig, smoothing, gravity
    "Kf", "cf", "m_red", "v_width", "frame_width", "g",
    # equilibrium and the ram's sine
    "yh_eq", "Fc0", "amp", "freq", "phase",
)  # fmt: skip
IDX = {n: i for i, n in enumerate(P_NAMES)}


def params(model, height, amplitude, frequency, phase=0.0) -> np.ndarray:
    """The parameter vector for one rig run of a `pantojax.Pantograph` model."""
    import pantojax as pj

    load = pj.RamLoad(pj.Sine(amplitude, frequency, phase))
    eq = pj.equilibrium(model, height, load)
    fr, hd, rg, sm = model.frame, model.head, model.rig, model.smoothing
    c = pj.stop_law_constants(hd)
    values = {
        **{n: getattr(fr, n) for n in P_NAMES[:17]},
        "Kh": hd.Kh, "Bh": hd.Bh, "Bhc": hd.Bhc, "brkwy": hd.brkwy, "Khstf": hd.Khstf,
        "w": hd.w, "B_imp": hd.B_imp, "B": c["B"], "z0": c["z0"], "F02": c["F02"],
        "F01": c["F01"], "Kf": rg.Kf, "cf": rg.cf, "m_red": rg.m_red,
        "v_width": sm.head_velocity, "frame_width": sm.frame_rate, "g": model.g,
        "yh_eq": eq.y_h, "Fc0": eq.F_c, "amp": amplitude, "freq": frequency, "phase": phase,
    }  # fmt: skip
    return np.array([float(values[n]) for n in P_NAMES])


def rest_state(model, height) -> np.ndarray:
    import pantojax as pj

    eq = pj.equilibrium(model, height, pj.RamLoad(pj.Sine(0.0, 1.0)))
    return np.array([float(eq.theta1), 0.0, float(eq.y_h), 0.0])


def rhs(t, y, p, out):
    """dy/dt into `out` for state y = (theta1, theta1', y_h, y_h')."""
    l1, l2, r1, r2, rb, offst, theta0 = p[0], p[1], p[2], p[3], p[4], p[5], p[6]
    m1, m2, mc, mk, I1, I2 = p[7], p[8], p[9], p[10], p[11], p[12]
    Kb, Bb, Bbc, preten = p[13], p[14], p[15], p[16]
    Kh, Bh, Bhc, brkwy, Khstf, w, B_imp = p[17], p[18], p[19], p[20], p[21], p[22], p[23]
    B, z0, F02, F01 = p[24], p[25], p[26], p[27]
    Kf, cf, m_red, vw, fw, g = p[28], p[29], p[30], p[31], p[32], p[33]
    yh_eq, Fc0, amp, freq, phase = p[34], p[35], p[36], p[37], p[38]

    th1, th1d, yh, yhd = y[0], y[1], y[2], y[3]
    s1, c1 = math.sin(th1), math.cos(th1)
    th2 = math.acos(-(l1 * c1 + offst) / l2)
    s2, c2 = math.sin(th2), math.cos(th2)
    q = l1 * s1 / (l2 * s2)  # -d th2 / d th1
    dq = l1 * (c1 * s2 + s1 * c2 * q) / (l2 * s2 * s2)
    d3 = l1 * c1 - l2 * c2 * q  # d y_c / d th1
    dd3 = -l1 * s1 - l2 * c2 * dq - l2 * s2 * q * q
    yc = l1 * s1 + l2 * s2
    # velocity Jacobian of the upper link's centre of mass, and its derivative
    vx = -l1 * s1 + q * r2 * s2
    vy = l1 * c1 - q * r2 * c2
    dvx = -l1 * c1 + dq * r2 * s2 - q * q * r2 * c2
    dvy = -l1 * s1 - dq * r2 * c2 - q * q * r2 * s2
    inertia = I1 + m1 * r1 * r1 + mk * l1 * l1 + I2 * q * q + m2 * (vx * vx + vy * vy)
    inertia += mc * d3 * d3
    cent = I2 * q * dq + m2 * (vx * dvx + vy * dvy) + mc * d3 * dd3  # = I' / 2
    # -dV/dth1: gravity on the four masses, base spring PRETEN s + Kb s^2 / 2
    dgrav = g * (m1 * r1 * c1 + mk * l1 * c1 + m2 * (l1 * c1 - r2 * c2 * q) + mc * d3)
    s = rb * math.cos(th1 + theta0)
    ds = -rb * math.sin(th1 + theta0)
    torque = -(dgrav + (preten + Kb * s) * ds)

    # head suspension (3.1) with viscous, impact and smoothed Coulomb damping
    ycd = d3 * th1d
    z, zd = yh - yc, yhd - ycd
    if z < 0.0:
        spring = brkwy - Kh * z
    elif z <= w:
        spring = F02 - math.exp(B * (z + z0))
    else:
        spring = F01 - Khstf * z
    sgn_v = zd / math.sqrt(zd * zd + vw * vw)
    on_stops = 0.25 * (1.0 + z / math.sqrt(z * z + w * w)) * (1.0 + sgn_v)
    Fh = spring - ((Bh + B_imp * on_stops) * zd + Bhc * sgn_v)

    # rig ram through the head-flex spring
    arg = 2.0 * math.pi * freq * t + phase
    r = amp * math.sin(arg)
    rd = amp * 2.0 * math.pi * freq * math.cos(arg)
    Fc = Fc0 + Kf * (yh - yh_eq - r) + cf * (yhd - rd)

    Q = torque - (Bb * th1d + Bbc * th1d / math.sqrt(th1d * th1d + fw * fw)) - Fh * d3
    out[0] = th1d
    out[1] = (Q - cent * th1d * th1d) / inertia
    out[2] = yhd
    out[3] = (Fh - m_red * g - Fc) / m_red


def observe(ts, ys, p) -> dict:
    """frame_m and head_rel_m (changes from rest) from states (n, 4) at `ts`."""
    l1, l2, offst = p[IDX["l1"]], p[IDX["l2"]], p[IDX["offst"]]
    th1 = ys[:, 0]
    th2 = np.arccos(-(l1 * np.cos(th1) + offst) / l2)
    yc = l1 * np.sin(th1) + l2 * np.sin(th2)
    z = ys[:, 2] - yc
    return {"yc": yc, "z": z}


def numpy_rhs(p):
    """A `fun(t, y)` for scipy.integrate.solve_ivp."""
    out = np.empty(4)

    def fun(t, y):
        rhs(t, y, p, out)
        return out.copy()

    return fun


# --------------------------------------------------------------------------------------------
# Dormand-Prince 5(4) with dense output (the tableau and interpolant of scipy's RK45), an
# integral step-size controller like diffrax's PIDController default (safety 0.9, factors
# 0.2..10, RMS error norm); written for numba but runs (slowly) as plain Python too.

_C = np.array([0.0, 1 / 5, 3 / 10, 4 / 5, 8 / 9, 1.0])
_A = np.array(
    [
        [0.0, 0.0, 0.0, 0.0, 0.0],
        [1 / 5, 0.0, 0.0, 0.0, 0.0],
        [3 / 40, 9 / 40, 0.0, 0.0, 0.0],
        [44 / 45, -56 / 15, 32 / 9, 0.0, 0.0],
        [19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729, 0.0],
        [9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656],
    ]
)
_B = np.array([35 / 384, 0.0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84])
_E = np.array([-71 / 57600, 0.0, 71 / 16695, -71 / 1920, 17253 / 339200, -22 / 525, 1 / 40])
_P = np.array(
    [
        [1.0, -8048581381 / 2820520608, 8663915743 / 2820520608, -12715105075 / 11282082432],
        [0.0, 0.0, 0.0, 0.0],
        [0.0, 131558114200 / 32700410799, -68118460800 / 10900136933, 87487479700 / 32700410799],
        [0.0, -1754552775 / 470086768, 14199869525 / 1410260304, -10690763975 / 1880347072],
        [0.0, 127303824393 / 49829197408, -318862633887 / 49829197408,
         701980252875 / 199316789632],
        [0.0, -282668133 / 205662961, 2019193451 / 616988883, -1453857185 / 822651844],
        [0.0, 40617522 / 29380423, -110615467 / 29380423, 69997945 / 29380423],
    ]
)  # fmt: skip


def dopri5(f, ts, y0, p, rtol, atol, dt0, max_steps):
    """Integrate y' = f(t, y, p) from ts[0], returning states at `ts` (n, 4) and steps taken.

    Returns (ys, steps); steps < 0 means max_steps was reached.
    """
    n = y0.size
    nt = ts.size
    ys = np.empty((nt, n))
    ys[0] = y0
    K = np.empty((7, n))
    ytmp = np.empty(n)
    y = y0.copy()
    ynew = np.empty(n)
    t = ts[0]
    t1 = ts[nt - 1]
    dt = dt0
    f(t, y, p, K[0])
    k_out = 1
    steps = 0
    while t < t1:
        if steps >= max_steps:
            return ys, -steps
        steps += 1
        if t + dt > t1:
            dt = t1 - t
        for s in range(1, 6):
            for i in range(n):
                acc = y[i]
                for j in range(s):
                    acc += dt * _A[s, j] * K[j, i]
                ytmp[i] = acc
            f(t + _C[s] * dt, ytmp, p, K[s])
        for i in range(n):
            acc = y[i]
            for j in range(6):
                acc += dt * _B[j] * K[j, i]
            ynew[i] = acc
        f(t + dt, ynew, p, K[6])
        err = 0.0
        for i in range(n):
            e = 0.0
            for j in range(7):
                e += dt * _E[j] * K[j, i]
            scale = atol + rtol * max(abs(y[i]), abs(ynew[i]))
            err += (e / scale) ** 2
        err = math.sqrt(err / n)
        if err <= 1.0:
            tnew = t + dt
            # dense output for every save time inside (t, tnew]
            while k_out < nt and ts[k_out] <= tnew:
                x = (ts[k_out] - t) / dt
                for i in range(n):
                    acc = 0.0
                    for j in range(7):
                        qj = 0.0
                        xp = x
                        for m in range(4):
                            qj += _P[j, m] * xp
                            xp *= x
                        acc += K[j, i] * qj
                    ys[k_out, i] = y[i] + dt * acc
                k_out += 1
            t = tnew
            for i in range(n):
                y[i] = ynew[i]
                K[0, i] = K[6, i]
        factor = 10.0 if err == 0.0 else 0.9 * err ** (-0.2)
        dt *= min(10.0, max(0.2, factor))
    return ys, steps


def compile_numba():
    """(rhs, dopri5) compiled by numba, or None when numba is not installed."""
    try:
        import numba
    except ImportError:
        return None
    nrhs = numba.njit(cache=False, fastmath=False)(rhs)
    ndp = numba.njit(cache=False, fastmath=False)(dopri5)
    return nrhs, ndp


def check_against_jax(model, height, amplitude=0.005, frequency=6.0, n=50, seed=0) -> float:
    """Largest relative difference between this port's rates and pantojax's, at random states
    near rest (the sanity check the benchmark prints)."""
    import jax.numpy as jnp

    import pantojax as pj

    p = params(model, height, amplitude, frequency)
    field = pj.make_field(model, pj.RamLoad(pj.Sine(amplitude, frequency)), height)
    rng = np.random.default_rng(seed)
    x0 = rest_state(model, height)
    out = np.empty(4)
    worst = 0.0
    for _ in range(n):
        y = x0 + rng.normal(size=4) * np.array([0.02, 0.2, 0.004, 0.2])
        t = rng.uniform(0, 1)
        rhs(t, y, p, out)
        ref = np.asarray(field(t, {"x": jnp.asarray(y), "a": jnp.zeros((0,))}, None)["x"])
        worst = max(worst, float(np.max(np.abs(out - ref) / (np.abs(ref) + 1e-9))))
    return worst


def compile_numba_parallel(nrhs, ndp):
    """A numba `prange` loop over runs (all cores) around the compiled Dormand-Prince loop:
    sweep(ts, y0, P (runs, len(P_NAMES)), rtol, atol, dt0, max_steps) -> (ys, steps)."""
    import numba

    @numba.njit(parallel=True, cache=False)
    def sweep(ts, y0, P, rtol, atol, dt0, max_steps):
        out = np.empty((P.shape[0], ts.size, y0.size))
        steps = np.empty(P.shape[0], dtype=np.int64)
        for i in numba.prange(P.shape[0]):
            ys, s = ndp(nrhs, ts, y0, P[i], rtol, atol, dt0, max_steps)
            out[i] = ys
            steps[i] = s
        return out, steps

    return sweep
