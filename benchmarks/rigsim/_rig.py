"""The rig, many runs at once: a vectorised vector field over "lanes" (one lane = one run of
one variant of the rig) and a fixed-step classical Runge-Kutta integrator.

State of a lane (12 columns; displacements in m from static rest unless stated):

    0 y, 1 y'    control-bar height (absolute, m) - the frame's coordinate (`_frame`)
    2 yb, 3 yb'  the flexing control bar (`bar_flex`): a mass m_b on a link spring to the
                 frame's top; when off it is carried along with y
    4 yh, 5 yh'  reduced head mass (absolute, m)
    6 xl, 7 xl'  a mass m_l hung on the bar off the load path (`link_mode`), absolute
    8 xs, 9 xs'  a mass m_s hung on the head mass (`head_mode`), absolute
    10 zh        bristle deflection of the head-suspension friction (m)
    11 zf        bristle deflection of the base-pivot friction (rad)

Physics, each in its own formulation (none is pantojax's):

- frame: M(y) y'' + M'(y) y'^2 / 2 = -V'(y) - B_b (dth1/dy)^2 y' - tau_f dth1/dy + forces
  on the bar; a hung mass (mode) or the flexing bar is taken out of the bar's lumped mass m_c
  so the frame is as heavy as before and the static balance unchanged;
- suspension: the stop law (3.1) written through its joins
  F = BRKWY - (K_h / B)(exp(B z) - 1) on [0, w], B = ln(K_hstf / K_h) / w, linear outside;
  or a true stop: the free precompressed spring BRKWY - K_h z and a penalty contact on z > 0
  (stiffness k_s, its onset rounded quadratically over w_s, Hunt-Crossley damping
  1.5 alpha F_el z');
- friction (head and pivot): the Dahl / LuGre bristle law (no Stribeck, sigma1 = 0):
  zb' = v - |v| zb / z_ss, F = F_c zb / z_ss (pre-sliding deflection z_ss), not a smoothed
  sign;
- impact damping: B_imp min(z / w, 1)+ max(z', 0), growing with the depth into the stops;
- modes: absolute coordinates, spring and damper tuned to f with ratio zeta;
- ram timing: the head sees the command late by `delay`, or on a clock running (1 + eps)
  fast against the recorder's from t_rec (a time-base error);
- the ram drives the head mass through K_f (with c_f): F_c = F_c0 + K_f bl(yh - r) +
  c_f (yh' - r'), bl the identity or a backlash dead zone; air drag -c |yh'| yh' on the
  head; a hardening frame -k3 (y - H)^3 on the bar.

Static rest is solved here: F_h = -V'(H) for the frame held at H, the suspension's rest
deflection by bisection of the stop law, F_c0 = F_h - m_red g.
"""

from __future__ import annotations

import numpy as np

N_STATES = 12
Z_SS = 1e-6  # m, head friction's pre-sliding deflection
TH_SS = 1e-6  # rad, pivot friction's pre-sliding rotation


def command(lane, t):
    """The ram command (value, rate) of each lane at time t (s; scalar or per lane):
    A e(t) [sin p + h2 sin(2 p + p2) + h3 sin(3 p + p3)], p = 2 pi f t + p1, faded in
    by e = (1 - cos(pi t / ramp)) / 2."""
    w = 2 * np.pi * lane["freq"]
    p = w * t + lane["p1"]
    s = np.sin(p) + lane["h2"] * np.sin(2 * p + lane["p2"])
    s = s + lane["h3"] * np.sin(3 * p + lane["p3"])
    sd = w * (
        np.cos(p)
        + 2 * lane["h2"] * np.cos(2 * p + lane["p2"])
        + 3 * lane["h3"] * np.cos(3 * p + lane["p3"])
    )
    ramp = lane["ramp"]
    u = np.clip(t / ramp, 0.0, 1.0)
    e = np.where(t <= 0, 0.0, np.where(u < 1, 0.5 * (1 - np.cos(np.pi * u)), 1.0))
    ed = np.where((t > 0) & (u < 1), 0.5 * np.pi / ramp * np.sin(np.pi * u), 0.0)
    return lane["amp"] * e * s, lane["amp"] * (ed * s + e * sd)


def stop_law(lane, z, zd):
    """Spring (and stop-contact) force across the suspension, N (compressive positive)."""
    Kh, w, Khs, F0 = lane["Kh"], lane["w"], lane["Khstf"], lane["brkwy"]
    B = np.log(Khs / Kh) / w
    zc = np.clip(z, 0.0, w)
    f2 = F0 - Kh / B * (np.exp(B * zc) - 1.0)
    fw = F0 - Kh / B * (np.exp(B * w) - 1.0)
    thesis = np.where(z < 0, F0 - Kh * z, np.where(z <= w, f2, fw - Khs * (z - w)))
    ws = lane["w_stop"]
    pen = np.where(z <= 0, 0.0, np.where(z < ws, z * z / (2 * ws), z - ws / 2))
    contact = lane["k_stop"] * pen * (1.0 + 1.5 * lane["hc_alpha"] * zd)
    true = F0 - Kh * z - np.maximum(contact, 0.0)
    return np.where(lane["true_stop"], true, thesis)


def rest(lane, tab):
    """Adds the static rest to `lane` (in place): F_h0, z0 (suspension rest deflection),
    F_c0, yh0."""
    hid = lane["hid"]
    Fh = -tab.lookup(hid, np.zeros(hid.shape))[2]
    lo, hi = np.full(hid.shape, -0.05), np.full(hid.shape, 0.01)
    for _ in range(100):  # the stop law decreases in z
        mid = 0.5 * (lo + hi)
        above = stop_law(lane, mid, 0.0) > Fh
        lo, hi = np.where(above, mid, lo), np.where(above, hi, mid)
    lane["F_h0"] = Fh
    lane["z0"] = 0.5 * (lo + hi)
    lane["F_c0"] = Fh - lane["m_red"] * lane["g"]
    lane["yh0"] = lane["H"] + lane["z0"]


def initial_state(lane):
    X = np.zeros((lane["H"].size, N_STATES))
    X[:, 0] = X[:, 2] = lane["H"]
    X[:, 4] = lane["yh0"]
    return X


def rates(t, X, lane, tab, ram=None):
    """dX/dt for every lane; `ram`: None (the lanes' `command`) or a function of the
    per-lane time giving the ram (value, rate) of every lane (`_commanded`)."""
    g = lane["g"]
    y, yd, yb, ybd, yh, yhd = X[:, 0], X[:, 1], X[:, 2], X[:, 3], X[:, 4], X[:, 5]
    xl, xld, xs, xsd, zh, zf = X[:, 6], X[:, 7], X[:, 8], X[:, 9], X[:, 10], X[:, 11]
    H, flex = lane["H"], lane["flex"]
    M, Mp, Vp, th1p = tab.lookup(lane["hid"], y - H)
    ys, ysd = np.where(flex, yb, y), np.where(flex, ybd, yd)
    z, zd = yh - ys, yhd - ysd
    # suspension
    F_h = (
        stop_law(lane, z, zd)
        - lane["Bh"] * zd
        - lane["Bhc"] * zh / Z_SS
        - lane["B_imp"] * np.clip(z / lane["w"], 0.0, 1.0) * np.maximum(zd, 0.0)
    )
    # ram and contact
    # the ram the head sees: late by `delay`, on a clock running (1 + eps) fast from `t_rec`
    tt = t - lane["delay"] + lane["eps"] * (t - lane["t_rec"])
    r, rd = command(lane, tt) if ram is None else ram(tt)
    rd = rd * (1.0 + lane["eps"])
    d = (yh - lane["yh0"]) - r
    b = lane["backlash"]
    F_c = lane["F_c0"] + lane["Kf"] * (d - np.clip(d, -b, b)) + lane["cf"] * (yhd - rd)
    # modes (absolute coordinates; forces on their carriers, weight included)
    wl, zl = 2 * np.pi * lane["f_l"], lane["zeta_l"]
    ul, uld = xl - (y - H), xld - yd
    al = -(wl**2 * ul + 2 * zl * wl * uld)
    R_l = -lane["m_l"] * al - lane["m_l"] * g
    ws_, zs = 2 * np.pi * lane["f_s"], lane["zeta_s"]
    us, usd = xs - (yh - lane["yh0"]), xsd - yhd
    as_ = -(ws_**2 * us + 2 * zs * ws_ * usd)
    R_s = -lane["m_s"] * as_ - lane["m_s"] * g
    # the flexing bar
    wb, zb, mb = 2 * np.pi * lane["f_b"], lane["zeta_b"], lane["m_b"]
    v, vd = yb - y, ybd - yd
    link = wb**2 * v + 2 * zb * wb * vd
    on_top = np.where(flex, -(lane["F_h0"] + mb * g) + mb * link, -F_h)
    # frame
    omega = th1p * yd
    Q = (
        -(Vp - (lane["m_l"] + mb) * g)
        - lane["Bb"] * th1p * omega
        - lane["Bbc"] * zf / TH_SS * th1p
        + on_top
        + R_l
        - lane["k3"] * (y - H) ** 3
    )
    ydd = (Q - 0.5 * Mp * yd * yd) / (M - lane["m_l"] - mb)
    ybdd = np.where(flex, -link + (lane["F_h0"] - F_h) / np.where(flex, mb, 1.0), ydd)
    # head
    mh = lane["m_red"] - lane["m_s"]
    drag = -lane["c_drag"] * np.abs(yhd) * yhd
    yhdd = (F_h - mh * g - F_c + R_s + drag) / mh
    out = np.empty_like(X)
    out[:, 0], out[:, 1], out[:, 2], out[:, 3] = yd, ydd, ybd, ybdd
    out[:, 4], out[:, 5] = yhd, yhdd
    out[:, 6], out[:, 7] = xld, al
    out[:, 8], out[:, 9] = xsd, as_
    out[:, 10:] = 0.0  # the bristles are advanced between steps (`bristles`)
    return out


def _dahl(b, dx, ss):
    """The Dahl bristle after a monotonic displacement dx: the law db/dx = 1 - sgn(dx) b/ss
    is rate-independent, so this is exact whatever the speed."""
    s = np.sign(dx)
    return s * ss + (b - s * ss) * np.exp(-np.abs(dx) / ss)


def bristles(X0, X1, lane, tab):
    """X1 with both bristles advanced from X0's over the displacement X0 -> X1."""
    flex = lane["flex"]
    z0 = X0[:, 4] - np.where(flex, X0[:, 2], X0[:, 0])
    z1 = X1[:, 4] - np.where(flex, X1[:, 2], X1[:, 0])
    # pivot rotation over the step: dth1 = (dth1/dy) dy at the step's middle
    th1p = tab.lookup(lane["hid"], 0.5 * (X0[:, 0] + X1[:, 0]) - lane["H"])[3]
    X1 = X1.copy()
    X1[:, 10] = _dahl(X0[:, 10], z1 - z0, Z_SS)
    X1[:, 11] = _dahl(X0[:, 11], th1p * (X1[:, 0] - X0[:, 0]), TH_SS)
    return X1


def _step(t, X, dt, lane, tab, ram=None):
    """One RK4 step with the bristles held at their mid-step value (predicted from the
    step's start rates), then advanced exactly over the step's displacement: a midpoint
    rule for the friction, second order like the rest."""
    k1 = rates(t, X, lane, tab, ram)
    Xm = X.copy()
    Xm[:, 10:] = bristles(X, X + 0.5 * dt * k1, lane, tab)[:, 10:]
    k1 = rates(t, Xm, lane, tab, ram)
    k2 = rates(t + dt / 2, Xm + dt / 2 * k1, lane, tab, ram)
    k3 = rates(t + dt / 2, Xm + dt / 2 * k2, lane, tab, ram)
    k4 = rates(t + dt, Xm + dt * k3, lane, tab, ram)
    return bristles(X, Xm + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4), lane, tab)


def sensors(X, lane):
    """(frame_m, head_rel_m): the bar (the flexing one when there is one) and the head
    relative to it, changes from rest."""
    ys = np.where(lane["flex"], X[:, 2], X[:, 0])
    return ys - lane["H"], X[:, 4] - ys - lane["z0"]


def integrate(lane, tab, *, duration, rate_hz, save_every, ram=None):
    """Classical RK4 at `rate_hz` from rest; returns (t, frame, head) saved every
    `save_every` steps, arrays (lanes, samples). `ram`: see `rates`."""
    dt = 1.0 / rate_hz
    n = int(round(duration * rate_hz))
    X = initial_state(lane)
    nsave = n // save_every + 1
    frame = np.empty((X.shape[0], nsave))
    head = np.empty((X.shape[0], nsave))
    frame[:, 0], head[:, 0] = sensors(X, lane)
    for i in range(n):
        X = _step(i * dt, X, dt, lane, tab, ram)
        if (i + 1) % save_every == 0:
            j = (i + 1) // save_every
            frame[:, j], head[:, j] = sensors(X, lane)
    if not np.all(np.isfinite(X)):
        raise FloatingPointError("rig simulation diverged (non-finite state)")
    return np.arange(nsave) * dt * save_every, frame, head
