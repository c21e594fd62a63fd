"""The result of a fit: a frozen object whose `to_json` is the `fitted.json` document.

`FitResult.to_json()` returns the document `python -m fit` writes (`fitted.json`, and what
`--json` prints), key for key and in the same order; `FitResult.from_json` reads it back, so
`FitResult.from_json(r.to_json()) == r`. The parameters are typed (`ParameterEstimate`); the
other sections are the JSON values themselves (their fields: `notes` in the document, and
docs/errors.md for stderr, at_bound and the covariance).
"""

from __future__ import annotations

import copy
import dataclasses
from typing import Any

from pantojax import InputError

from ._optimise import NO_COVARIANCE

FORMAT = "pantojax-fit/1"


def check_document(doc, *, fmt: str, fields: set, where: str) -> None:
    """InputError unless `doc` is a mapping of format `fmt` with no field outside `fields`."""
    if not isinstance(doc, dict) or doc.get("format") != fmt:
        got = doc.get("format") if isinstance(doc, dict) else type(doc).__name__
        raise InputError(f"format {got!r} (expected {fmt!r})", where=where)
    unknown = sorted(set(doc) - fields)
    if unknown:
        raise InputError(f"unknown field {unknown[0]!r} (expected {sorted(fields)})",
                         where=where)


@dataclasses.dataclass(frozen=True, kw_only=True)
class ParameterEstimate:
    """One fitted parameter: its value and standard errors, in the parameter's unit.

    `stderr` is the Gauss-Newton one, `stderr_robust` the window-clustered sandwich one; both
    are None, with `stderr_reason` saying why, for a parameter at a bound or one the data do
    not fix. `at_bound` is "lower", "upper" or None.
    """

    key: str
    value: float
    stderr: float | None
    stderr_robust: float | None
    relative_stderr: float | None
    unit: str
    weakly_identified: bool
    at_bound: str | None
    stderr_reason: str | None = None
    start: float
    bounds: tuple[float, float]

    def to_json(self) -> dict:
        d = dataclasses.asdict(self)
        if self.stderr_reason is None:
            del d["stderr_reason"]
        d["bounds"] = list(self.bounds)
        return d

    @classmethod
    def from_json(cls, d: dict) -> ParameterEstimate:
        return cls(**{**d, "bounds": tuple(d["bounds"])})


@dataclasses.dataclass(frozen=True, kw_only=True)
class FitResult:
    """A fitted model's parameters, its gaps by run and band, and how the optimiser ended.

    The fields are the sections of `fitted.json` in their order; `figures` (file names in
    the results folder) is None when no figures were made. `wall_time_s` is the whole job's.
    """

    format: str = FORMAT
    config: str
    dataset: dict
    parameters: dict[str, ParameterEstimate]
    correlation: dict
    runs: list
    loss: dict
    fit_gap: dict
    heldout_gap: dict
    optimiser: dict
    windows: dict
    # the recorder's artefacts found in the records and taken out (fit/_artefacts.py);
    # None in documents written before the fit looked for them
    artefacts: dict | None = None
    notes: dict
    identifiability: Any
    figures: list[str] | None = None
    wall_time_s: float

    @property
    def values(self) -> dict[str, float]:
        """Fitted value per parameter (short name, e.g. "K_h"), in its unit."""
        return {n: p.value for n, p in self.parameters.items()}

    @property
    def covariance_failed(self) -> bool:
        """True when the fit ended where its Jacobian is not finite: no standard errors."""
        return self.optimiser["covariance"]["reason"] == NO_COVARIANCE

    def to_json(self) -> dict:
        """The `fitted.json` document (JSON types only)."""
        doc = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.name == "figures" and v is None:
                continue
            if f.name == "parameters":
                v = {n: p.to_json() for n, p in v.items()}
            doc[f.name] = copy.deepcopy(v)
        return doc

    @classmethod
    def from_json(cls, doc: dict, *, where: str = "fitted.json") -> FitResult:
        """A `FitResult` from a `fitted.json` document; InputError if it is not one."""
        check_document(doc, fmt=FORMAT, fields={f.name for f in dataclasses.fields(cls)},
                       where=where)
        try:
            params = {n: ParameterEstimate.from_json(p) for n, p in doc["parameters"].items()}
            return cls(**{**doc, "parameters": params})
        except (KeyError, TypeError, AttributeError) as e:
            raise InputError(f"not a fitted.json document ({e})", where=where) from None
