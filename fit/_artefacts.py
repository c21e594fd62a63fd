"""Recorder artefacts taken out before the fit (`fit.artefacts: auto`, docs/fit.md).

A real recorder adds to every channel what no rig does: mains pickup at 50 or 60 Hz, slow
drift with the sensors' offsets, and the anti-alias filter's lag and roll-off. Left in,
they bend the fitted parameters (on the independent simulator's artefact cases, B_h by 8 of
its standard errors, m_red by 8, K_h by 2-9). The diagnosis's detectors find them from the
records alone, without the model (docs/diagnose.md, "Measurement artefacts"):

1. mains lines (`fit.diagnose.noise.find_lines`), removed from the records;
2. slow drift of the records (`fit.diagnose.drift.find_drift`). It is not subtracted: a
   rig run started from rest settles slowly (the head's mean position as the suspension
   breaks away, the frame's), which a record alone cannot tell from drift, and which the
   model reproduces. Where the records drift, each window is instead fitted up to a
   constant per channel (`fit._loss.Problem.free_offsets`): over a window of a fraction of
   a second a sensor's drift is its offset, and only the model can tell an offset from the
   rig's mean position;
3. the recorder's filter, seen in the ram's noise (`fit.diagnose.recorder.detect`): the
   model is driven by the ram with the filter taken out, and its responses are seen
   through the filter (`fit.diagnose.recorder.through_recorder`,
   `WindowSet.response_filter`), as the rig's were; only the linear part of a rig
   commutes with a filter, so filtering the drive alone is not the same.

Records without artefacts come through unchanged: nothing is found, and the fit is the one
it was (bit for bit).
"""

from __future__ import annotations

import dataclasses

from .diagnose import recorder as _recorder
from .diagnose.drift import drifting_sensors
from .diagnose.noise_model import remove_lines, remove_record_drift
from .diagnose.options import DEFAULTS
from .diagnose.stats import estimate_frequency


@dataclasses.dataclass(frozen=True)
class Artefacts:
    """What was found in the records and taken out (`fitted.json`'s `artefacts`)."""

    mode: str
    lines: tuple = ()  # `where`-style entries of the mains lines removed
    drift: tuple = ()  # entries of the drift seen in the records, one per run and channel
    recorder: object = None  # fit.diagnose.recorder.RecorderFilter, or None

    @property
    def free_offsets(self) -> bool:
        """Whether windows are compared up to a constant per channel (the records drift)."""
        return bool(self.drift)

    @property
    def filtered(self) -> bool:
        """Whether the model's responses are seen through a detected recorder filter."""
        r = self.recorder
        return r is not None and r.detected and r.shape is not None

    def to_json(self) -> dict:
        return {
            "mode": self.mode,
            "mains_lines": [dict(e) for e in self.lines],
            "drift": [dict(e) for e in self.drift],
            "offsets_profiled": self.free_offsets,
            "recorder_filter": None if self.recorder is None else self.recorder.summary(),
            "responses_through_filter": self.filtered,
        }

    def lines_of_text(self) -> list[str]:
        """One line per kind found, for the progress log (nothing when none was)."""
        out = []
        if self.lines:
            fl = sorted({f"{e['frequency_hz']:g}" for e in self.lines})
            out.append(f"mains pickup at {', '.join(fl)} Hz removed"
                       f" ({len(self.lines)} channel lines)")
        if self.drift:
            out.append(f"drift in {len(self.drift)} run-channels of the records: windows"
                       " fitted up to the sensors' offsets")
        if self.filtered:
            out.append(f"recorder filter in the ram's noise (half power at"
                       f" {self.recorder.half_power():.2f} x the rate): the model's"
                       " responses seen through it")
        return out


def from_records(spec, ds):
    """(Artefacts, cleaned dataset): mains lines found and removed, and drift looked for
    (not removed), for `spec.artefacts` ("none": nothing looked for, the dataset as it
    is)."""
    if spec.artefacts == "none":
        return Artefacts("none"), ds
    freqs = _freqs(ds)
    lines, ds = remove_lines(ds, spec, freqs, DEFAULTS)
    found, _subtracted, examined = remove_record_drift(ds, spec, freqs, DEFAULTS)
    drift, _settling = drifting_sensors(found, examined)  # one run alone: settling
    return Artefacts("auto", tuple(lines), tuple(drift)), ds


def with_recorder(artefacts: Artefacts, prep):
    """(Artefacts, Prepared): the recorder's filter looked for in the ram's noise of the
    prepared windows (their ram fits), and, when one is found, attached to both window
    sets (the model's response channels are seen through it)."""
    if artefacts.mode == "none":
        return artefacts, prep
    rec = _recorder.detect_in(prep.dataset, prep.W_fit, prep.W_held)
    arte = dataclasses.replace(artefacts, recorder=rec)
    if not arte.filtered:
        return arte, prep
    freqs = _freqs(prep.dataset)
    return arte, dataclasses.replace(
        prep,
        W_fit=_recorder.through_recorder(prep.W_fit, arte.recorder, freqs),
        W_held=_recorder.through_recorder(prep.W_held, arte.recorder, freqs),
    )


def _freqs(ds) -> dict:
    return {r.id: estimate_frequency(r) for r in ds.runs}
