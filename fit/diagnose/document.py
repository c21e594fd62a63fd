"""The parts of the diagnosis's JSON document built from its stages (`diagnosis.diagnose`
assembles them; the schema is docs/diagnose.md's)."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from .._run import band_gaps, channel_gaps_of, short_name, total_gap
from .._spec import FitSpec
from .stats import pooled_gap, signal_power

if TYPE_CHECKING:
    from .diagnosis import _Fitted, _Refits


def slow_motion(entries) -> list:
    return [{k: e[k] for k in ("run", "channel", "amplitude_m", "p_value")} for e in entries]


def where_doc(artefacts: list, where_all: list) -> list:
    where_sig = sorted((e for e in where_all if e["model_error"]), key=lambda e: -e["excess_gap"])
    return artefacts + [
        {
            "kind": "model_error",
            "run": e["run"],
            "frequency_hz": e["frequency_hz"],
            "channel": e["channel"],
            "gap": e["gap"],
            "excess_gap": e["excess_gap"],
            "noise_floor": e["noise_floor"],
            "role": e["role"],
            "dominant": max(e["components"], key=e["components"].get),
        }
        for e in where_sig
    ]


def heldout_doc(rf: _Refits, after, excess_before, scale) -> dict:
    before, noise_rss_test = rf.before, rf.noise_rss_test
    return {
        "runs": list(rf.test_ids),
        "training_runs": list(rf.train_ids),
        "noise_floor_gap": (
            math.sqrt(noise_rss_test / max(signal_power(rf.W_test, scale), 1e-300))
            if noise_rss_test is not None
            else None
        ),
        "excess_power_fraction_before": (
            excess_before / before.rss if before is not None else None
        ),
        "by_band_before": before.by_band if before is not None else None,
        "by_band_after": after.by_band if after is not None else None,
        "per_run_before": before.per_run if before is not None else None,
        "per_run_after": after.per_run if after is not None else None,
    }


def baseline_doc(b: _Fitted, spec: FitSpec) -> dict:
    base = b.base
    return {
        "source": base.source,
        "parameters": {short_name(k): v for k, v in base.values.items()},
        "iterations": base.iterations,
        "seconds": base.seconds,
        "fit_runs": list(b.prep.fit_ids),
        "heldout_runs": list(b.prep.heldout_ids),
        "gap_all_runs": total_gap(b.ev_all),
        "gap_fit_runs": pooled_gap(b.ev_all, b.prep.fit_ids),
        "at_bounds": list(base.at_bounds),
        "ill_conditioned": base.ill_conditioned,
        "note": base.note,
        "by_band_all_runs": band_gaps(spec, b.ds, b.ev_all),
        # channels the baseline misses by more than their own signal on the fit runs
        "missed_channels": missed(b),
    }


def missed(b: _Fitted) -> dict:
    """Channel -> gap on the fit runs, for the channels the baseline misses by more than
    their own signal."""
    return {c: g for c, g in channel_gaps_of(b.ev_all, b.prep.fit_ids).items() if g > 1.0}
