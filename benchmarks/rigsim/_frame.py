"""The BS129 frame written a second time: the control-bar height y is the coordinate.

pantojax takes the lower-link angle theta1 as its coordinate and writes the generalized
inertia in closed form. Here the coordinate is the control bar's height y itself (so the
head suspension's force acts on it with unit lever), the knuckle is found as the
intersection of two circles, every velocity Jacobian d(position)/dy is taken by the
complex step (exact to rounding, no formula for it is written), and

    T = M(y) y'^2 / 2,   M(y) = sum m |dP/dy|^2 + I1 (dth1/dy)^2 + I2 (dth2/dy)^2,
    V(y) = g sum m P_y + PRETEN s + Kb s^2 / 2,   s = rb cos(th1 + theta0),

so Lagrange gives M y'' + M'(y) y'^2 / 2 = -V'(y) + Q. M, M' (central differences of M),
V' (complex step) and dth1/dy are tabulated once per operating height on a 2 um grid over
+-4 cm and read by linear interpolation (interpolation error ~1e-12 relative).

Numbers come from `configs/bs129.yaml` (read as data with yaml; nothing of pantojax is
imported).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / "configs" / "bs129.yaml"
_H = 1e-30  # complex step
HALF_RANGE_M = 0.04  # tabulated control-bar excursion either side of rest
GRID_M = 2e-6


def read_config(path: Path = CONFIG) -> dict:
    """{section: {key: value}} of a pantojax config (the numbers only)."""
    doc = yaml.safe_load(Path(path).read_text())
    out = {}
    for sec in ("frame", "head", "rig", "smoothing", "environment", "operating"):
        out[sec] = {k: float(v["value"]) for k, v in (doc.get(sec) or {}).items()}
    return out


@dataclasses.dataclass(frozen=True)
class FrameData:
    l1: float
    l2: float
    r1: float
    r2: float
    rb: float
    offst: float
    theta0: float
    m1: float
    m2: float
    mc: float
    mk: float
    I1: float
    I2: float
    Kb: float
    preten: float
    g: float

    @classmethod
    def from_config(cls, cfg: dict) -> FrameData:
        f = cfg["frame"]
        return cls(
            f["l1"], f["l2"], f["r1"], f["r2"], f["rb"], f["offst"], f["theta0"], f["m1"],
            f["m2"], f["mc"], f["mk"], f["I1"], f["I2"], f["K_b"], f["PRETEN"],
            cfg["environment"]["g"],
        )  # fmt: skip


def _angle_rate(u, du):
    """d(angle of vector u)/dy from u and du/dy (no arctan: complex-safe inputs)."""
    return (u[0] * du[1] - u[1] * du[0]) / (u[0] ** 2 + u[1] ** 2)


def positions(fr: FrameData, y):
    """Points of the linkage for control-bar height y (real or complex): the knuckle D as
    the lower of the intersections of |D| = l1 and |D - E| = l2, E = (-offst, y)."""
    ex, ey = -fr.offst + 0.0 * y, y
    d = np.sqrt(ex * ex + ey * ey)
    a = (fr.l1**2 - fr.l2**2 + d * d) / (2.0 * d)
    h = np.sqrt(fr.l1**2 - a * a)
    # (ey, -ex) / d is GE turned clockwise: the branch with the knuckle ahead of G
    D = (a * ex / d + h * ey / d, a * ey / d - h * ex / d)
    P1 = (fr.r1 / fr.l1 * D[0], fr.r1 / fr.l1 * D[1])
    P2 = (D[0] + fr.r2 / fr.l2 * (ex - D[0]), D[1] + fr.r2 / fr.l2 * (ey - D[1]))
    return {"E": (ex, ey), "D": D, "P1": P1, "P2": P2}


def _potential(fr: FrameData, y, preten):
    p = positions(fr, y)
    cos1, sin1 = p["D"][0] / fr.l1, p["D"][1] / fr.l1
    s = fr.rb * (cos1 * np.cos(fr.theta0) - sin1 * np.sin(fr.theta0))
    grav = fr.g * (fr.m1 * p["P1"][1] + fr.mk * p["D"][1] + fr.m2 * p["P2"][1] + fr.mc * y)
    return grav + preten * s + 0.5 * fr.Kb * s * s


def inertia_and_lever(fr: FrameData, y):
    """(M(y), dth1/dy) for real y (arrays): kinetic energy by complex-step Jacobians."""
    y = np.asarray(y, dtype=float)
    p = positions(fr, y + 1j * _H)
    v = {k: (np.imag(x[0]) / _H, np.imag(x[1]) / _H) for k, x in p.items()}
    r = {k: (np.real(x[0]), np.real(x[1])) for k, x in p.items()}
    w1 = _angle_rate(r["D"], v["D"])
    u2 = (r["E"][0] - r["D"][0], r["E"][1] - r["D"][1])
    du2 = (v["E"][0] - v["D"][0], v["E"][1] - v["D"][1])
    w2 = _angle_rate(u2, du2)

    def sq(k):
        return v[k][0] ** 2 + v[k][1] ** 2

    M = (
        fr.m1 * sq("P1") + fr.mk * sq("D") + fr.m2 * sq("P2") + fr.mc * sq("E")
        + fr.I1 * w1**2 + fr.I2 * w2**2
    )  # fmt: skip
    return M, w1


def dV(fr: FrameData, y, preten=None):
    """V'(y), N: minus the static force the suspension must push down with to hold y."""
    preten = fr.preten if preten is None else preten
    y = np.asarray(y, dtype=float)
    return np.imag(_potential(fr, y + 1j * _H, preten)) / _H


def calibrated_preten(fr: FrameData, height: float, uplift: float, head_mass: float) -> float:
    """PRETEN giving the static uplift `uplift` (N) at `height` for a head of `head_mass`:
    uplift = -V'(y) - m_h g, and V' is affine in PRETEN."""
    v0, v1 = dV(fr, height, 0.0), dV(fr, height, 1.0)
    return float((-(uplift + head_mass * fr.g) - v0) / (v1 - v0))


@dataclasses.dataclass(frozen=True)
class Tables:
    """M, M', V', dth1/dy on a uniform grid of y - height, one row per height."""

    heights: tuple
    M: np.ndarray
    Mp: np.ndarray
    Vp: np.ndarray
    th1p: np.ndarray

    def lookup(self, hid, dy):
        """(M, M', V', dth1/dy) at y = heights[hid] + dy (arrays of lanes)."""
        u = (dy + HALF_RANGE_M) / GRID_M
        n = self.M.shape[1]
        i = np.clip(u.astype(np.int64), 0, n - 2)
        f = u - i
        out = []
        for T in (self.M, self.Mp, self.Vp, self.th1p):
            a, b = T[hid, i], T[hid, i + 1]
            out.append(a + f * (b - a))
        return out


def tables(fr: FrameData, heights) -> Tables:
    n = int(round(2 * HALF_RANGE_M / GRID_M)) + 1
    dy = -HALF_RANGE_M + GRID_M * np.arange(n)
    rows = {k: [] for k in ("M", "Mp", "Vp", "th1p")}
    for h in heights:
        M, th1p = inertia_and_lever(fr, h + dy)
        rows["M"].append(M)
        rows["Mp"].append(np.gradient(M, GRID_M))
        rows["Vp"].append(dV(fr, h + dy))
        rows["th1p"].append(th1p)
    return Tables(tuple(float(h) for h in heights), **{k: np.array(v) for k, v in rows.items()})
