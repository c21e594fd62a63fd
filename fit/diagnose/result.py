"""The result of a diagnosis: a frozen object whose `to_json` is the `diagnosis.json`
document (docs/diagnose.md documents each field)."""

from __future__ import annotations

import copy
import dataclasses
import math
from typing import Any

import numpy as np

from pantojax import InputError

from .._result import check_document

FORMAT = "pantojax-diagnose/1"


def clean(x):
    """JSON-safe copy: numpy scalars to Python, non-finite floats to None."""
    if isinstance(x, dict):
        return {str(k): clean(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [clean(v) for v in x]
    if isinstance(x, np.ndarray):
        return clean(x.tolist())
    if isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


@dataclasses.dataclass(frozen=True, kw_only=True)
class Diagnosis:
    """Where the fitted model misses the data, which catalogued effects explain it, and how
    far the held-out gap shrinks with them.

    The fields are the sections of `diagnosis.json` in their order: `verdict` is
    "explained", "unexplained" or "no_significant_gap"; `chosen` the effects added, in
    order; `where` the artefacts and run-channels with model error; `ranking` the
    candidates of the first step; `effects` the chosen effects with their share of the
    excess held-out power; `left_out` effects chosen at a step and left out once later
    ones made them redundant. `figures` (file names) is None when none were drawn. `arrays`
    holds what the figures are drawn from; it is not part of the document.
    """

    format: str = FORMAT
    verdict: str
    where: list
    ranking: list
    chosen: list[str]
    effects: list
    # chosen effects that those chosen after them made redundant (an old document has none)
    left_out: list = dataclasses.field(default_factory=list)
    steps: list
    heldout_gap_before: float | None
    heldout_gap_after: float | None
    heldout: dict
    gap_map: list
    noise: dict
    scores: dict
    baseline: dict
    thresholds: dict
    dataset: dict
    config: str
    wall_time_s: float
    figures: list[str] | None = None
    arrays: Any = dataclasses.field(default=None, compare=False, repr=False)

    @classmethod
    def from_document(cls, doc: dict, arrays=None) -> Diagnosis:
        """From the pipeline's document (numpy values allowed; made JSON-safe here)."""
        fields = {f.name for f in dataclasses.fields(cls)} - {"arrays"}
        extra = sorted(set(doc) - fields)
        if extra:  # a new section of the document needs its field here
            raise TypeError(f"Diagnosis has no field for the document's {extra[0]!r}")
        return cls(**clean(doc), arrays=arrays)

    def to_json(self) -> dict:
        """The `diagnosis.json` document (JSON types only)."""
        doc = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.name == "arrays" or (f.name == "figures" and v is None):
                continue
            doc[f.name] = copy.deepcopy(v)
        return doc

    @classmethod
    def from_json(cls, doc: dict, *, where: str = "diagnosis.json") -> Diagnosis:
        """A `Diagnosis` from a `diagnosis.json` document; InputError if it is not one."""
        fields = {f.name for f in dataclasses.fields(cls)} - {"arrays"}
        check_document(doc, fmt=FORMAT, fields=fields, where=where)
        try:
            return cls(**doc)
        except TypeError as e:
            raise InputError(f"not a diagnosis.json document ({e})", where=where) from None
