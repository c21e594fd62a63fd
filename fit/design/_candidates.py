"""Candidate rig runs: what the thesis's test rig can drive (Sec. 3.5).

The rig is a hydraulic ram rigidly attached to the head centre, driving "a quasi sinusoidal
input displacement with frequencies from 1 Hz to 20 Hz", with amplitudes of 0.3 to 1 cm,
within a 5 cm peak-to-peak stroke. A candidate is one run: an ideal sine, a multi-sine
(Schroeder phases, peak scaled to the amplitude) or a linear chirp, of one duration. Its
ram trace is a function of time here; multi-sines and chirps reach the simulator as recorded
traces (`pantojax.trace`), as the fit drives every window.
"""

import dataclasses
import math

import numpy as np

from pantojax import InputError

# The thesis rig (Sec. 3.5): frequency range, peak-to-peak stroke, the amplitudes it ran
RIG_F_MIN_HZ, RIG_F_MAX_HZ = 1.0, 20.0
RIG_STROKE_M = 0.05
DEFAULT_AMPLITUDES_M = (0.003, 0.005, 0.01)
# multi-sine component sets, Hz (below break-away, around the 6 Hz resonance, above it)
MULTISINE_SETS = ((2.0, 5.0, 9.0), (4.0, 6.0, 8.0, 12.0))
SENSOR_RANGE_M = {"head_rel_m": 0.025, "frame_m": 0.05}  # head LVDT 5 cm, frame DCDT 10 cm


@dataclasses.dataclass(frozen=True)
class Candidate:
    """One rig run.

    Attributes:
        kind: 'sine', 'multisine' or 'chirp'.
        frequencies_hz: the sine's frequency; the multi-sine's components; the chirp's
            start and end.
        amplitude_m: peak ram displacement from rest, m.
        duration_s: recorded duration, s (its test time).
    """

    kind: str
    frequencies_hz: tuple
    amplitude_m: float
    duration_s: float

    @property
    def nominal_hz(self) -> float:
        """The manifest's `frequency_hz`: the sine's frequency, else the highest component,
        so that a fit's frequency split treats the run by its fastest content."""
        return float(max(self.frequencies_hz))

    @property
    def label(self) -> str:
        f = "-".join(f"{x:g}" for x in self.frequencies_hz)
        return f"{self.kind} {f} Hz, {self.amplitude_m * 1e3:g} mm, {self.duration_s:g} s"

    def ident(self, i: int) -> str:
        f = "-".join(f"{x:g}" for x in self.frequencies_hz).replace(".", "p")
        return f"d{i:02d}_{self.kind}_{f}hz_{self.amplitude_m * 1e3:g}mm".replace(".", "p")

    def ram(self, t, start_s: float = 0.0):
        """Ram displacement at times t (s from the start of the motion), m. A chirp holds
        its first frequency until `start_s` (the run-up) and sweeps over the recorded
        duration after it."""
        t = np.asarray(t, dtype=float)
        a = self.amplitude_m
        if self.kind == "sine":
            return a * np.sin(2 * np.pi * self.frequencies_hz[0] * t)
        if self.kind == "multisine":
            return a * _multisine(self.frequencies_hz, t)
        f0, f1 = self.frequencies_hz
        tau = np.clip(t - start_s, 0.0, self.duration_s)
        return a * np.sin(2 * np.pi * (f0 * t + 0.5 * (f1 - f0) / self.duration_s * tau**2))

    def to_manifest(self, ident: str, trace_file: str | None) -> dict:
        d = {
            "id": ident,
            "file": f"{ident}.csv",
            "frequency_hz": self.nominal_hz,
            "amplitude_m": self.amplitude_m,
            "duration_s": self.duration_s,
            "excitation": self.kind,
            "frequencies_hz": list(self.frequencies_hz),
        }
        if trace_file is not None:
            d["ram_trace"] = trace_file
        return d


def _multisine(freqs, t):
    """Unit-peak sum of equal sines with Schroeder phases (low crest factor)."""
    n = len(freqs)
    phases = [-math.pi * k * (k + 1) / n for k in range(n)]

    def total(tt):
        return sum(np.sin(2 * np.pi * f * tt + p) for f, p in zip(freqs, phases))

    peak = float(np.max(np.abs(total(np.linspace(0.0, 1.0 / _gcd_hz(freqs), 20001)))))
    return total(t) / peak


def _gcd_hz(freqs, resolution=1000):
    g = 0
    for f in freqs:
        g = math.gcd(g, int(round(f * resolution)))
    return g / resolution


@dataclasses.dataclass(frozen=True)
class Grid:
    """The candidate grid: every sine at `frequencies_hz` x `amplitudes_m`, the multi-sines
    and chirps at every amplitude, each at every duration."""

    frequencies_hz: tuple
    amplitudes_m: tuple
    durations_s: tuple
    multisines: tuple = MULTISINE_SETS
    chirps: tuple = ()


def check_rig(grid: Grid, *, where: str = "--amplitudes") -> None:
    """Amplitudes and frequencies the rig can drive, or InputError."""
    for a in grid.amplitudes_m:
        if not (math.isfinite(a) and 0 < a <= RIG_STROKE_M / 2):
            raise InputError(
                f"amplitude {a:g} m is not one the rig can drive: expected 0 < amplitude <="
                f" {RIG_STROKE_M / 2:g} m (half the ram's {RIG_STROKE_M:g} m peak-to-peak"
                " stroke)",
                where=where,
            )
    for f in grid.frequencies_hz:
        if not (RIG_F_MIN_HZ <= f <= RIG_F_MAX_HZ):
            raise InputError(
                f"frequency {f:g} Hz is outside the rig's {RIG_F_MIN_HZ:g}-{RIG_F_MAX_HZ:g} Hz",
                where="--frequencies",
            )


def candidates(grid: Grid, *, fit_role=None) -> list[Candidate]:
    """Every candidate of the grid whose content the configured fit would fit (`fit_role`:
    frequency -> 'fit' | 'heldout'; None keeps all)."""
    out = []
    keep = (lambda f: fit_role(f) == "fit") if fit_role else (lambda f: True)
    for d in grid.durations_s:
        for a in grid.amplitudes_m:
            out += [Candidate("sine", (float(f),), a, d) for f in grid.frequencies_hz if keep(f)]
            out += [Candidate("multisine", tuple(s), a, d) for s in grid.multisines if keep(max(s))]
            out += [Candidate("chirp", tuple(c), a, d) for c in grid.chirps if keep(max(c))]
    return out
