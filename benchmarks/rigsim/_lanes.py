"""Lane parameters: the rig's true values (from the config, as data) and every effect's
parameter at its off value; a lane list is stacked into arrays for `_rig`."""

from __future__ import annotations

import numpy as np

from . import _frame

# True values of the parameters the fit frees, relative to the config's start values: the
# rig is not the config (a fit started at the truth would prove little).
TRUTH_FACTORS = {"Kh": 1.04, "Bh": 1.10, "brkwy": 0.97, "Kf": 1.08, "m_red": 0.93}
# The rig's own Coulomb friction is zero: a Coulomb law sticks, and pantojax's smoothed sign
# (5 mm/s wide) creeps instead, by 25-90 um at 3 Hz and 1.5 mm, several times the sensor
# noise (benchmarks/README_diagnose.md); friction is one of the withheld effects instead, and
# the benchmark's config sets B_hc = B_bc = 0 too.
FRICTION_FREE = {"Bhc": 0.0, "Bbc": 0.0}


def base(cfg: dict, *, truth_factors=None) -> dict:
    """One lane's parameters at the rig's truth, every effect off."""
    hd, rg, fr = cfg["head"], cfg["rig"], cfg["frame"]
    lane = dict(
        Kh=hd["K_h"], Bh=hd["B_h"], Bhc=hd["B_hc"], brkwy=hd["BRKWY"], Khstf=hd["K_hstf"],
        w=hd["w"], B_imp=hd["B_imp"], Kf=rg["K_f"], cf=rg["c_f"], m_red=rg["m_red"],
        Bb=fr["B_b"], Bbc=fr["B_bc"], g=cfg["environment"]["g"],
        # true stop (off: the thesis's law)
        true_stop=False, k_stop=hd["K_hstf"], w_stop=1e-4, hc_alpha=0.0,
        # modes, bar, outside effects (off)
        m_l=0.0, f_l=10.0, zeta_l=0.03, m_s=0.0, f_s=20.0, zeta_s=0.03,
        flex=False, m_b=0.0, f_b=50.0, zeta_b=0.03,
        c_drag=0.0, k3=0.0, backlash=0.0, delay=0.0, eps=0.0, t_rec=0.0,
        # ram command
        amp=0.0, freq=1.0, h2=0.0, p2=0.0, h3=0.0, p3=0.0, p1=0.0, ramp=0.5,
        H=cfg["operating"]["height"],
    )  # fmt: skip
    for k, f in (TRUTH_FACTORS if truth_factors is None else truth_factors).items():
        lane[k] *= f
    lane.update(FRICTION_FREE)
    return lane


def stack(lanes: list[dict], tab: _frame.Tables) -> dict:
    """Arrays of lanes for `_rig` (heights mapped to the tables' rows), rest included."""
    from . import _rig

    out = {k: np.array([ln[k] for ln in lanes]) for k in lanes[0]}
    hs = np.asarray(tab.heights)
    out["hid"] = np.array([int(np.argmin(np.abs(hs - h))) for h in out["H"]])
    if np.any(np.abs(hs[out["hid"]] - out["H"]) > 1e-12):
        raise ValueError("a lane's height has no frame table")
    _rig.rest(out, tab)
    return out


def frame_for(cfg: dict) -> _frame.FrameData:
    """The frame with PRETEN calibrated as the config asks (uplift at operating.height)."""
    fr = _frame.FrameData.from_config(cfg)
    op = cfg["operating"]
    if "calibrate_uplift" in op:
        p = _frame.calibrated_preten(fr, op["height"], op["calibrate_uplift"], cfg["head"]["m_h"])
        fr = _frame.FrameData(**{**fr.__dict__, "preten": p})
    return fr
