"""The thesis's Chapter 2 claims, one function each: from the study tables to a dict of
figure, thesis (the statement), measured (what this model gives) and agrees (bool)."""

import numpy as np

ADEQUATE_NRMS = 0.10  # head NRMS, nonlinear against linear, below which the linear model holds


def _claim(figure: str, thesis: str, measured: str, agrees) -> dict:
    return {"figure": figure, "thesis": thesis, "measured": measured, "agrees": bool(agrees)}


def adequacy_threshold(sweep: list[dict], *, window: float) -> dict:
    """Where the linear model stops being adequate over the 1 Hz amplitude sweep: the
    first amplitude with the head NRMS at or above `ADEQUATE_NRMS`, and the amplitude from
    which it stays above."""
    amps = np.array([r["amplitude_m"] for r in sweep])

    def first_over(col):
        v = np.array([r[col] for r in sweep])
        over = np.flatnonzero(v >= ADEQUATE_NRMS)
        return float(amps[over[0]]) if over.size else None

    def stays_over(col):
        v = np.array([r[col] for r in sweep])
        under = np.flatnonzero(v < ADEQUATE_NRMS)
        if under.size == 0:
            return float(amps[0])
        return float(amps[under[-1] + 1]) if under[-1] + 1 < amps.size else None

    return {
        "criterion": (
            f"normalised RMS difference of the head trajectory (nonlinear minus "
            f"linear, over the RMS of the linear one) below {ADEQUATE_NRMS:g}, "
            f"over the first {window:g} s from rest at 1 Hz"
        ),
        "first_inadequate_m": {
            "geometry_only": first_over("nrms_head_geometry_window"),
            "full": first_over("nrms_head_full_window"),
        },
        "inadequate_from_m": {
            "geometry_only": stays_over("nrms_head_geometry_window"),
            "full": stays_over("nrms_head_full_window"),
        },
        "late_window_first_inadequate_m": {
            "geometry_only": first_over("nrms_head_geometry_late"),
            "full": first_over("nrms_head_full_late"),
        },
        "thesis": "the linear model stops being adequate at about 20 cm (1 Hz)",
    }


def linear_adequacy(sweep: list[dict], *, window: float) -> dict:
    """Figs. 2.10, 2.13-2.15: adequate at 1 cm, no longer at 30 cm (1 Hz)."""
    one_cm = next(r for r in sweep if abs(r["amplitude_m"] - 0.01) < 1e-9)
    thirty = next(r for r in sweep if abs(r["amplitude_m"] - 0.30) < 1e-9)
    return _claim(
        "2.10, 2.13-2.15",
        "the linear model represents the response well at small excursions "
        "(1 cm) but no longer at large ones (30 cm) at 1 Hz",
        f"head NRMS over the first {window:g} s, geometry only: "
        f"{one_cm['nrms_head_geometry_window']:.3f} at 1 cm, "
        f"{thirty['nrms_head_geometry_window']:.3f} at 30 cm; full model "
        f"{one_cm['nrms_head_full_window']:.3f} / "
        f"{thirty['nrms_head_full_window']:.3f}",
        one_cm["nrms_head_geometry_window"] < ADEQUATE_NRMS
        and thirty["nrms_head_geometry_window"] >= ADEQUATE_NRMS,
    )


def stops(table: list[dict]) -> list[dict]:
    """Figs. 2.16 and 2.17 from the (stops, linear suspension) rows at 1 Hz, 10 cm."""
    st_, li_ = table
    ratio = st_["contact_force_peak_N"] / li_["contact_force_peak_N"]
    return [
        _claim(
            "2.16",
            "with stops, longer periods of loss of contact and larger displacements "
            "than with a linear suspension (1 Hz, 10 cm)",
            f"loss-of-contact fraction {st_['loss_of_contact_fraction']:.3f} "
            f"(stops) vs {li_['loss_of_contact_fraction']:.3f} (linear); largest "
            f"separation {st_['separation_max_m'] * 100:.1f} vs "
            f"{li_['separation_max_m'] * 100:.1f} cm",
            st_["loss_of_contact_fraction"] > li_["loss_of_contact_fraction"]
            and st_["separation_max_m"] > li_["separation_max_m"],
        ),
        _claim(
            "2.17",
            "the stop suspension's contact force is larger, yet not too different "
            "from the linear case",
            f"peak contact force {st_['contact_force_peak_N']:.0f} N (stops) vs "
            f"{li_['contact_force_peak_N']:.0f} N (linear), ratio {ratio:.2f}",
            1.0 < ratio < 1.5,
        ),
    ]


def head_friction(table: list[dict]) -> dict:
    """Fig. 2.19: peaks grow with head friction 0 / 10 / 20 N (linear suspension)."""
    hf = [r["contact_force_peak_N"] for r in table]
    hfs = [r["contact_force_peak_N"] for r in table[3:]]
    return _claim(
        "2.19",
        "head-suspension Coulomb friction causes larger contact-force spikes",
        f"peak contact force {hf[0]:.0f} / {hf[1]:.0f} / {hf[2]:.0f} N at "
        f"0 / 10 / 20 N (linear suspension); {hfs[0]:.0f} / {hfs[1]:.0f} / "
        f"{hfs[2]:.0f} N with stops",
        hf[0] < hf[1] < hf[2],
    )


def base_friction(table: list[dict]) -> dict:
    """Figs. 2.20-2.21: base friction 0 / 10 / 20 Nm changes the peaks little (~1000 N)."""
    bf = [r["contact_force_peak_N"] for r in table[:3]]
    spread = (max(bf) - min(bf)) / np.mean(bf)
    return _claim(
        "2.20-2.21",
        "base-pivot friction 0 / 10 / 20 Nm has little effect; contact-force "
        "peaks are about 1000 N for all",
        f"peak contact force {bf[0]:.0f} / {bf[1]:.0f} / {bf[2]:.0f} N "
        f"(spread {spread * 100:.0f} % of the mean)",
        spread < 0.15 and all(600.0 < b < 1500.0 for b in bf),
    )


def baseline(table: list[dict]) -> dict:
    """Figs. 2.22-2.23 from the (baseline, geometry only, linear model) rows."""
    b, g, ln = table
    return _claim(
        "2.22-2.23",
        "the baseline nonlinearities together compound the undesirable response "
        "and give large contact forces",
        f"loss of contact {b['loss_of_contact_fraction']:.3f} (baseline) vs "
        f"{ln['loss_of_contact_fraction']:.3f} (linear model), "
        f"{g['loss_of_contact_fraction']:.3f} (geometry only); peak contact "
        f"force {b['contact_force_peak_N']:.0f} vs "
        f"{ln['contact_force_peak_N']:.0f} / {g['contact_force_peak_N']:.0f} N",
        b["loss_of_contact_fraction"] > ln["loss_of_contact_fraction"]
        and b["contact_force_peak_N"] > ln["contact_force_peak_N"],
    )
