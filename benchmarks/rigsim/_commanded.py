"""Runs driven by a stated ram command: the data maker of the test-design benchmark
(`benchmarks/design.py`), which simulates the runs a test plan asks for.

A run's command is what a plan hands the test engineer, from the start of the motion (from
rest, no fade-in): either a sum of sines (`sines`: (frequency Hz, amplitude m, phase rad)
each), or a sampled trace (`trace`: times s, ram m), followed by the servo as a natural
cubic spline through its samples (value and rate). The ram sensor records the command.
Everything else is the rig of `_rig` with every effect off, at the rig's true values
(`_lanes.base`, friction-free).
"""

from __future__ import annotations

import numpy as np
from scipy.interpolate import CubicSpline

from . import _frame, _lanes, _rig

SIM_RATE_HZ = 8000.0  # the integrator's fixed step (as the withheld-effect benchmark's)


def _ram(commands, dt: float, n_steps: int):
    """The function of the per-lane time giving every lane's ram (value, rate)."""
    k = max(len(c.get("sines", ())) for c in commands)
    F, A, P = (np.zeros((len(commands), max(k, 1))) for _ in range(3))
    for i, c in enumerate(commands):
        for j, (f, a, p) in enumerate(c.get("sines", ())):
            F[i, j], A[i, j], P[i, j] = f, a, p
    traced = [i for i, c in enumerate(commands) if "trace" in c]
    # a trace is tabulated once at the RK4's stage times (every half step) from its spline
    half = dt / 2
    grid = np.arange(2 * n_steps + 3) * half
    tab_v = np.zeros((len(traced), grid.size))
    tab_r = np.zeros((len(traced), grid.size))
    for row, i in enumerate(traced):
        ts, xs = (np.asarray(v, dtype=float) for v in commands[i]["trace"])
        sp = CubicSpline(ts, xs, bc_type="natural")
        inside = np.clip(grid, ts[0], ts[-1])
        tab_v[row], tab_r[row] = sp(inside), np.where(grid <= ts[-1], sp(inside, 1), 0.0)
    w = 2 * np.pi * F

    def ram(tt):
        tt = np.broadcast_to(np.asarray(tt, dtype=float), (len(commands),))
        ph = w * tt[:, None] + P
        r = np.sum(A * np.sin(ph), axis=1)
        rd = np.sum(A * w * np.cos(ph), axis=1)
        if traced:
            idx = np.clip(np.rint(tt[traced] / half).astype(int), 0, grid.size - 1)
            rows = np.arange(len(traced))
            r[traced], rd[traced] = tab_v[rows, idx], tab_r[rows, idx]
        return r, rd

    return ram


def simulate_commanded(commands, cfg=None, *, lead_s: float, duration_s: float, rate_hz: float):
    """Noise-free records of commanded runs, all in one integration.

    Arguments:
        commands: one dict per run, `sines` or `trace` (module docstring).
        cfg: `_frame.read_config()`'s dict (default: configs/bs129.yaml).
        lead_s: simulated from rest before the recording starts (the run-up), s.
        duration_s: recorded, s.
        rate_hz: the recorder's rate, Hz (a divisor of 8 kHz).

    Returns (t, channels): t the recording's times from its start, s; channels `ram_m`,
    `frame_m`, `head_rel_m`, arrays (runs, samples), m.
    """
    cfg = _frame.read_config() if cfg is None else cfg
    every = int(round(SIM_RATE_HZ / rate_hz))
    if abs(every * rate_hz - SIM_RATE_HZ) > 1e-9:
        raise ValueError(f"rate {rate_hz:g} Hz does not divide {SIM_RATE_HZ:g} Hz")
    height = cfg["operating"]["height"]
    tab = _frame.tables(_lanes.frame_for(cfg), (height,))
    lanes = _lanes.stack([_lanes.base(cfg) for _ in commands], tab)
    dt = 1.0 / SIM_RATE_HZ
    n_steps = int(round((lead_s + duration_s) * SIM_RATE_HZ))
    ram = _ram(commands, dt, n_steps)
    t, frame, head = _rig.integrate(
        lanes, tab, duration=lead_s + duration_s, rate_hz=SIM_RATE_HZ, save_every=every, ram=ram
    )
    rec = slice(int(round(lead_s * rate_hz)), int(round((lead_s + duration_s) * rate_hz)) + 1)
    r = np.stack([ram(tk)[0] for tk in t[rec]], axis=1)
    ch = {"ram_m": r, "frame_m": frame[:, rec], "head_rel_m": head[:, rec]}
    return t[rec] - t[rec][0], ch


def truth(cfg=None) -> dict:
    """The rig's true values of the parameters a fit frees (pantojax config keys)."""
    lane = _lanes.base(_frame.read_config() if cfg is None else cfg)
    return {
        "head.K_h": lane["Kh"],
        "head.B_h": lane["Bh"],
        "head.BRKWY": lane["brkwy"],
        "rig.K_f": lane["Kf"],
        "rig.m_red": lane["m_red"],
    }
