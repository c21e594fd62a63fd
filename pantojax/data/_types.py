"""The dataset types (format `pantojax-traces/1`): a `Run` of recorded channels and the
`Dataset` that holds the runs and their manifest, with the format's constants."""

from __future__ import annotations

import dataclasses
import re
import types
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from .._errors import InputError

FORMAT = "pantojax-traces/1"
REQUIRED_CHANNELS = ("ram_m", "head_rel_m", "frame_m")
OPTIONAL_CHANNELS = ("base_m", "accel_m_s2")
REQUIRED_MANIFEST_KEYS = ("format", "name", "synthetic", "provenance", "operating_height_m", "runs")
RUN_KEYS = ("id", "file", "frequency_hz", "amplitude_m", "notes", "actual_frequency_hz")
# A displacement in metres beyond this is not a pantograph rig trace; it is almost always a
# file written in millimetres.
MAX_DISPLACEMENT_M = 0.5

_ID_PATTERN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")
# PyYAML (YAML 1.1) reads `5e-3` (no dot) as a string, so numeric strings are accepted.
_FLOAT_PATTERN = re.compile(r"^[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$")


@dataclasses.dataclass(frozen=True, eq=False)
class Run:
    """One excitation run: a time axis and its channels.

    Fields:
        id: the run's id, unique within its dataset (also the CSV's stem when written).
        file: the CSV it was read from (as the user spelled the dataset path), or None.
        frequency_hz: nominal excitation frequency, Hz.
        amplitude_m: nominal ram amplitude, m, or None when not stated.
        t_s: sample times, s, strictly increasing, shape (n,).
        channels: channel name -> float64 array of shape (n,); NaN marks a missing sample.
            Holds `ram_m`, `head_rel_m`, `frame_m` (when loaded), the optional `base_m`,
            `accel_m_s2`, and any unknown columns, in file order. Unknown columns are kept
            and not judged: their cells that are not numbers read as NaN, and neither the
            millimetre nor the finiteness check applies to them.
        notes: free text from the manifest entry.
        actual_frequency_hz: measured excitation frequency, Hz, when the manifest gives one.

    Arrays are stored read-only so that a frozen Run cannot be changed behind its back.
    """

    id: str
    file: Path | None
    frequency_hz: float
    amplitude_m: float | None
    t_s: np.ndarray
    channels: Mapping[str, np.ndarray]
    notes: str = ""
    actual_frequency_hz: float | None = None

    def __post_init__(self):
        t = _frozen_array(self.t_s)
        if t.ndim != 1 or t.size < 2:
            raise InputError(
                f"t_s must be a 1-D array of at least 2 samples, got shape {t.shape}",
                where=f"run {self.id!r}",
            )
        channels = {}
        for name, values in dict(self.channels).items():
            arr = _frozen_array(values)
            if arr.shape != t.shape:
                raise InputError(
                    f"channel {name!r} has shape {arr.shape}, expected {t.shape} like t_s",
                    where=f"run {self.id!r}",
                )
            channels[str(name)] = arr
        object.__setattr__(self, "t_s", t)
        object.__setattr__(self, "channels", types.MappingProxyType(channels))
        object.__setattr__(self, "frequency_hz", float(self.frequency_hz))
        if self.amplitude_m is not None:
            object.__setattr__(self, "amplitude_m", float(self.amplitude_m))
        if self.actual_frequency_hz is not None:
            object.__setattr__(self, "actual_frequency_hz", float(self.actual_frequency_hz))

    def channel(self, name: str) -> np.ndarray:
        """One channel's samples.

        Arguments:
            name: channel name, e.g. `"frame_m"`.

        Returns:
            The float64 array (NaN where a sample is missing).

        Raises:
            InputError: when the run has no such channel (the message lists those it has).
        """
        try:
            return self.channels[name]
        except KeyError:
            raise InputError(
                f"no channel {name!r}; this run has {', '.join(self.channels)}",
                where=str(self.file) if self.file is not None else f"run {self.id!r}",
            ) from None

    @property
    def sample_rate_hz(self) -> float:
        """Median of 1/dt over the run, Hz (robust to a few irregular steps)."""
        return float(np.median(1.0 / np.diff(self.t_s)))

    @property
    def n_samples(self) -> int:
        """Number of samples."""
        return int(self.t_s.size)

    @property
    def duration_s(self) -> float:
        """Time from the first to the last sample, s."""
        return float(self.t_s[-1] - self.t_s[0])


@dataclasses.dataclass(frozen=True, eq=False)
class Dataset:
    """A checked trace dataset: its manifest and its runs.

    Fields:
        name: dataset name.
        description: free text.
        synthetic: True for generated data, False for measured or digitised data.
        provenance: where the numbers came from and how they were made.
        operating_height_m: static control-bar height the runs were taken at, m.
        runs: the runs, in manifest order.
        root: the dataset folder (as the user spelled it), or None when not from disk.
        format: the format string, `pantojax-traces/1`.
    """

    name: str
    description: str
    synthetic: bool
    provenance: str
    operating_height_m: float
    runs: tuple[Run, ...]
    root: Path | None = None
    format: str = FORMAT

    def __post_init__(self):
        object.__setattr__(self, "runs", tuple(self.runs))

    def run(self, id: str) -> Run:
        """The run with this id.

        Arguments:
            id: run id, e.g. `"f06"`.

        Returns:
            The Run.

        Raises:
            InputError: when there is no such run (the message lists the ids present).
        """
        for run in self.runs:
            if run.id == id:
                return run
        raise InputError(
            f"no run {id!r}; runs present: {', '.join(self.ids)}",
            where=str(self.root) if self.root is not None else f"dataset {self.name!r}",
        )

    @property
    def ids(self) -> tuple[str, ...]:
        """Run ids, in manifest order."""
        return tuple(run.id for run in self.runs)

    @property
    def frequencies(self) -> tuple[float, ...]:
        """The distinct nominal excitation frequencies, Hz, ascending."""
        return tuple(sorted({run.frequency_hz for run in self.runs}))


def _frozen_array(values) -> np.ndarray:
    arr = np.array(values, dtype=np.float64)
    arr.setflags(write=False)
    return arr
