"""Thresholds and switches of the diagnosis (each documented in docs/diagnose.md; all
may be set in the config's `diagnose:` section)."""

from __future__ import annotations

import dataclasses
import math

from pantojax import InputError


@dataclasses.dataclass(frozen=True)
class DiagnoseOptions:
    """The diagnosis's thresholds and switches: the config's `diagnose:` section, each
    documented in docs/diagnose.md. `parse_options` reads and checks them; `to_json` is the
    `thresholds` section of diagnosis.json."""

    # family-wise level of the score tests, Bonferroni over every tested column
    alpha: float = 0.01
    # family-wise level of the noise tests (whiteness, ram cross-correlation), Bonferroni
    # over run-channels (and lags)
    alpha_noise: float = 0.01
    # Ljung-Box lags per window
    ljung_box_lags: int = 10
    # candidates refitted at each step, best scores first (only significant ones, and not
    # one whose column is that of a better one)
    top_k: int = 4
    # a candidate "accounts for the gap" when it removes at least this share of the excess
    # held-out residual power (residual power above the noise floor): effects that are
    # there remove nearly all of it (0.93-1.0 in the benchmark), surrogates for an effect
    # outside the catalogue up to ~0.86
    explained_fraction: float = 0.9
    # the held-out residual power must exceed the noise model's by at least this share of
    # itself for a gap to count as confirmed there (the noise power is estimated to ~10 %)
    min_excess_fraction: float = 0.25
    # LM iterations of each refit
    refit_iterations: int = 15
    # unscored lead of every diagnosis window, s (0: the config's windows as they are)
    burn_in_s: float = 0.0
    # share of each window (from its start) left out of the score test, where a candidate
    # mode's deflection, started at zero, has not yet settled
    score_skip_fraction: float = 0.4
    # mode grid spacing (ratio of neighbouring frequencies)
    grid_ratio: float = 1.2
    # difference order of the noise estimator
    noise_difference_order: int = 3
    # Monte Carlo realisations of the ram sensor's noise pushed through the fitted model
    noise_realisations: int = 3
    # held-out runs for the refit comparison, Hz (None: every second held-out run)
    test_hz: tuple | None = None
    # sequential selection: at most this many effects are added, one after another
    max_effects: int = 4
    # where no single refit of a step removes `explained_fraction` of the excess, the pairs
    # of this many leading candidates are also refitted together, and a pair that the
    # held-out runs confirm both ways (`entries.pair_entry`) is added in one step: a ram
    # delay beside impact damping each made the held-out fit worse alone (the baseline's
    # parameters dragged to stand in for the other) and explained 0.97 of it together
    # (benchmarks/README_diagnose.md); a candidate refitted beyond them whose own refit did
    # not earn its place is paired with each of them too, at most this many such pairs
    # (0 or 1: off)
    pair_refits: int = 3
    # an added effect must lower the held-out residual power by at least this share of the
    # noise model's power on the held-out windows (the noise power is estimated to ~10 %:
    # a smaller drop cannot be told from an error of the noise floor)
    step_margin: float = 0.1
    # and it must remove at least this share of the baseline's excess held-out power: on
    # independent data (benchmarks/rigsim) a planted 3 kg link mode was followed by a head
    # mode removing 0.3 % and a ram delay removing 0.03 % of the excess, both spurious, while
    # the shipped benches' second effects (true stops) remove 1.9 % and 11 %
    min_effect_share: float = 0.01
    # the sensor noise's spectrum: "auto" (white, unless the ram's noise shows a recorder's
    # anti-alias filter: then coloured by it, `fit.diagnose.recorder`), "white"
    # (difference-based variance per channel) or "estimated" (a coloured spectrum from the
    # whole residual, `fit.diagnose.noise.sensor_acov`: on the independent benchmark it took
    # model error for sensor noise and hid planted effects, benchmarks/README_diagnose.md)
    noise_spectrum: str = "auto"
    # the model's response channels seen through a recorder filter found in the ram's noise
    # ("auto": whenever one is detected, `fit.diagnose.recorder.through_recorder`; "none":
    # the model as it is): the harmonics a nonlinear rig makes itself reach the data
    # through the filter, and the model, driven by the filtered ram, without it
    recorder_response: str = "auto"
    # a valid refit of the same step whose penalised held-out improvement is within this of
    # the chosen effect's (a BIC difference) and whose held-out prediction change has at
    # least `alias_cosine` with the chosen one's is reported as its alias (`alias.py`)
    alias_evidence: float = 10.0
    alias_cosine: float = 0.9

    def to_json(self) -> dict:
        d = dataclasses.asdict(self)
        if d["test_hz"] is not None:
            d["test_hz"] = list(d["test_hz"])
        return d

    @classmethod
    def from_mapping(cls, values) -> DiagnoseOptions:
        """From a mapping of (some) option names to values, the rest at their defaults;
        an unknown name is a `KeyError` (checked input comes through `parse_options`)."""
        if isinstance(values, cls):
            return values
        unknown = set(values) - set(FIELDS)
        if unknown:
            raise KeyError(f"unknown diagnose options: {', '.join(sorted(unknown))}")
        d = dict(values)
        if d.get("test_hz") is not None:
            d["test_hz"] = tuple(d["test_hz"])
        return cls(**d)


DEFAULTS = DiagnoseOptions()
FIELDS = tuple(f.name for f in dataclasses.fields(DiagnoseOptions))



_CHOICES = {"noise_spectrum": ("auto", "white", "estimated"),
            "recorder_response": ("auto", "none")}


_INT_KEYS = {  # whole-number options and their smallest value
    "ljung_box_lags": 1,
    "top_k": 1,
    "max_effects": 1,
    "pair_refits": 0,
    "refit_iterations": 1,
    "noise_difference_order": 1,
    "noise_realisations": 1,
}


def parse_options(cfg) -> DiagnoseOptions:
    """The config's `diagnose:` section checked against DEFAULTS."""
    raw = cfg.sections.get("diagnose") or {}
    where = cfg.path
    if not isinstance(raw, dict):
        raise InputError(f"diagnose must be a mapping, got {raw!r}", where=where)
    out = {}
    for k, v in raw.items():
        if k not in FIELDS:
            raise InputError(
                f"unknown key diagnose.{k} (expected one of: {', '.join(FIELDS)})", where=where
            )
        if k == "test_hz":
            if v is not None and (
                not isinstance(v, list) or not all(isinstance(x, int | float) for x in v)
            ):
                raise InputError(f"diagnose.test_hz must be a list of Hz, got {v!r}", where=where)
            out[k] = None if v is None else tuple(float(x) for x in v)
            continue
        if k in _CHOICES:
            if v not in _CHOICES[k]:
                raise InputError(
                    f"diagnose.{k} must be one of {', '.join(_CHOICES[k])}, got {v!r}", where=where
                )
            out[k] = v
            continue
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise InputError(f"diagnose.{k} must be a number, got {v!r}", where=where)
        lowest = _INT_KEYS.get(k)
        if lowest is not None and (int(v) != v or v < lowest):
            raise InputError(f"diagnose.{k} must be a whole number >= {lowest}, got {v!r}",
                             where=where)
        if k in (
            "alpha",
            "alpha_noise",
            "explained_fraction",
            "min_excess_fraction",
            "min_effect_share",
            "score_skip_fraction",
            "alias_cosine",
        ) and not (0 <= v < 1 if k == "score_skip_fraction" else 0 < v < 1):
            raise InputError(f"diagnose.{k} must lie in (0, 1), got {v!r}", where=where)
        if k == "burn_in_s" and not v >= 0:
            raise InputError(f"diagnose.burn_in_s must be >= 0, got {v!r}", where=where)
        if k in ("step_margin", "alias_evidence") and not v >= 0:
            raise InputError(f"diagnose.{k} must be >= 0, got {v!r}", where=where)
        if k == "grid_ratio" and not v > 1.01:
            raise InputError(f"diagnose.grid_ratio must exceed 1.01, got {v!r}", where=where)
        out[k] = int(v) if k in _INT_KEYS else float(v)
    return DiagnoseOptions(**out)
