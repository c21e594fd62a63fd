"""Trace datasets (format `pantojax-traces/1`): read, checked and written at the edge.

Everything a fit consumes passes through here once, so a bad file is stopped with one message
that names the file, the line or field, the value and what was expected, before any model or
solver sees a NaN. Plain numpy is used on purpose: loading data should not need JAX.
"""

from __future__ import annotations

import dataclasses
import io
import math
import os
import re
import types
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from ._errors import InputError
from ._yaml import parse_yaml, read_text_utf8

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


# --------------------------------------------------------------------------------------------
# Data classes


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
            `accel_m_s2`, and any unknown columns, in file order.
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


# --------------------------------------------------------------------------------------------
# Loading


def load_dataset(path: str | os.PathLike) -> Dataset:
    """Read and check a `pantojax-traces/1` dataset.

    Arguments:
        path: the dataset folder, or its `manifest.yaml`.

    Returns:
        The Dataset, every run loaded and checked.

    Raises:
        InputError: on the first problem found, naming the file (as the user spelled the path),
            the field or CSV line, the bad value and what was expected.
    """
    path = Path(path)
    if path.is_dir():
        root, manifest_path = path, path / "manifest.yaml"
        if not manifest_path.is_file():
            raise InputError(
                f"no manifest.yaml in this folder; expected a {FORMAT} dataset folder "
                "holding manifest.yaml and one CSV per run",
                where=str(path),
            )
    elif path.is_file():
        root, manifest_path = path.parent, path
    else:
        raise InputError(
            "dataset not found; expected a dataset folder or its manifest.yaml", where=str(path)
        )

    manifest = _read_manifest(manifest_path)
    where = str(manifest_path)
    header = _check_manifest_header(manifest, where)
    entries = _check_run_entries(manifest["runs"], root, where)
    _check_no_orphan_csvs(root, entries, where)

    runs = []
    for entry in entries:
        t, channels = read_trace_csv(entry["path"])
        runs.append(
            Run(
                id=entry["id"],
                file=entry["path"],
                frequency_hz=entry["frequency_hz"],
                amplitude_m=entry.get("amplitude_m"),
                t_s=t,
                channels=channels,
                notes=entry.get("notes", ""),
                actual_frequency_hz=entry.get("actual_frequency_hz"),
            )
        )
    return Dataset(runs=tuple(runs), root=root, format=FORMAT, **header)


def _read_manifest(manifest_path: Path) -> Any:
    where = str(manifest_path)
    manifest = parse_yaml(read_text_utf8(manifest_path, where, "the manifest"), where)
    if manifest is None:
        raise InputError(
            f"empty manifest; expected a mapping with keys {', '.join(REQUIRED_MANIFEST_KEYS)}",
            where=where,
        )
    if not isinstance(manifest, dict):
        raise InputError(
            f"expected a mapping with keys {', '.join(REQUIRED_MANIFEST_KEYS)}, "
            f"got a {_yaml_type(manifest)}",
            where=where,
        )
    return manifest


def _check_manifest_header(manifest: dict, where: str) -> dict:
    if "format" not in manifest:
        raise InputError(f"missing key 'format'; expected format: {FORMAT}", where=where)
    if manifest["format"] != FORMAT:
        raise InputError(
            f"unknown format version {manifest['format']!r}; this version of pantojax reads "
            f"{FORMAT!r}",
            where=f"{where}: format",
        )
    missing = [key for key in REQUIRED_MANIFEST_KEYS if key not in manifest]
    if missing:
        raise InputError(
            f"missing required key{'s' if len(missing) > 1 else ''} {', '.join(missing)}; "
            f"a manifest needs {', '.join(REQUIRED_MANIFEST_KEYS)}",
            where=where,
        )
    name = manifest["name"]
    if not isinstance(name, str) or not name.strip():
        raise InputError(f"expected a non-empty string, got {name!r}", where=f"{where}: name")
    synthetic = manifest["synthetic"]
    if not isinstance(synthetic, bool):
        raise InputError(
            f"expected true or false, got {synthetic!r} ({_yaml_type(synthetic)})",
            where=f"{where}: synthetic",
        )
    provenance = manifest["provenance"]
    if not isinstance(provenance, str) or not provenance.strip():
        raise InputError(
            f"expected a non-empty string saying where the numbers came from, got {provenance!r}",
            where=f"{where}: provenance",
        )
    description = manifest.get("description", "")
    if description is None:
        description = ""
    if not isinstance(description, str):
        raise InputError(f"expected a string, got {description!r}", where=f"{where}: description")
    height = _positive_number(manifest["operating_height_m"], f"{where}: operating_height_m", "m")
    runs = manifest["runs"]
    if not isinstance(runs, list) or not runs:
        got = "an empty list" if runs == [] else f"{runs!r} ({_yaml_type(runs)})"
        raise InputError(f"expected a non-empty list of runs, got {got}", where=f"{where}: runs")
    return dict(
        name=name,
        description=description,
        synthetic=synthetic,
        provenance=provenance,
        operating_height_m=height,
    )


def _check_run_entries(runs: list, root: Path, where: str) -> list[dict]:
    entries = []
    seen_ids: dict[str, int] = {}
    seen_files: dict[Path, str] = {}
    for i, raw in enumerate(runs):
        at = f"{where}: runs[{i}]"
        if not isinstance(raw, dict):
            raise InputError(
                f"expected a mapping with keys id, file, frequency_hz, got {raw!r}", where=at
            )
        unknown = [str(key) for key in raw if key not in RUN_KEYS]
        if unknown:
            raise InputError(
                f"unknown key{'s' if len(unknown) > 1 else ''} {', '.join(unknown)}; "
                f"a run may have {', '.join(RUN_KEYS)}",
                where=at,
            )
        missing = [key for key in ("id", "file", "frequency_hz") if key not in raw]
        if missing:
            raise InputError(
                f"missing {', '.join(missing)}; each run needs id, file and frequency_hz",
                where=at,
            )
        run_id = raw["id"]
        if not isinstance(run_id, str) or not run_id.strip():
            raise InputError(
                f"expected a non-empty string, got {run_id!r} ({_yaml_type(run_id)}); "
                "quote ids that look like numbers",
                where=f"{at}.id",
            )
        at = f"{where}: runs[{i}] (id {run_id})"
        if run_id in seen_ids:
            raise InputError(
                f"duplicate run id {run_id!r}, already used by runs[{seen_ids[run_id]}]; "
                "run ids must be unique",
                where=f"{where}: runs[{i}].id",
            )
        seen_ids[run_id] = i
        file = raw["file"]
        if not isinstance(file, str) or not file.strip():
            raise InputError(
                f"expected a file name relative to the dataset folder, got {file!r}",
                where=f"{at}.file",
            )
        if Path(file).is_absolute():
            raise InputError(
                f"{file!r} is an absolute path; expected a file name relative to the dataset "
                "folder",
                where=f"{at}.file",
            )
        csv_path = root / file
        inside = csv_path.resolve().is_relative_to(root.resolve())
        if not inside:
            raise InputError(
                f"{file!r} resolves outside the dataset folder (after following links);"
                " expected a file inside it",
                where=f"{at}.file",
            )
        if not csv_path.is_file():
            raise InputError(
                f"file {file!r} not found (looked for {csv_path}); expected the run's CSV in "
                "the dataset folder",
                where=f"{at}.file",
            )
        key = csv_path.resolve()
        if key in seen_files:
            raise InputError(
                f"file {file!r} is already used by run {seen_files[key]!r}; "
                "each run needs its own CSV",
                where=f"{at}.file",
            )
        seen_files[key] = run_id
        entry = dict(
            id=run_id,
            path=csv_path,
            frequency_hz=_positive_number(raw["frequency_hz"], f"{at}.frequency_hz", "Hz"),
        )
        if raw.get("amplitude_m") is not None:
            entry["amplitude_m"] = _positive_number(raw["amplitude_m"], f"{at}.amplitude_m", "m")
        if raw.get("actual_frequency_hz") is not None:
            entry["actual_frequency_hz"] = _positive_number(
                raw["actual_frequency_hz"], f"{at}.actual_frequency_hz", "Hz"
            )
        notes = raw.get("notes")
        if notes is not None:
            if not isinstance(notes, str):
                raise InputError(f"expected a string, got {notes!r}", where=f"{at}.notes")
            entry["notes"] = notes
        entries.append(entry)
    return entries


def _check_no_orphan_csvs(root: Path, entries: list[dict], where: str) -> None:
    named = {entry["path"].resolve() for entry in entries}
    for csv_path in sorted(root.iterdir()):
        if csv_path.suffix.lower() == ".csv" and csv_path.is_file():
            if csv_path.resolve() not in named:
                raise InputError(
                    f"no manifest entry names {csv_path.name!r}; add a run for it to {where} "
                    "or move it out of the dataset folder",
                    where=str(csv_path),
                )


def _positive_number(value: Any, where: str, unit: str) -> float:
    number = _as_number(value)
    if number is None:
        raise InputError(
            f"expected a positive number in {unit}, got {value!r} ({_yaml_type(value)})",
            where=where,
        )
    if not math.isfinite(number) or number <= 0:
        raise InputError(f"expected a positive number in {unit}, got {value!r}", where=where)
    return number


def _as_number(value: Any) -> float | None:
    if isinstance(value, bool):
        return None
    if isinstance(value, (int, float)):
        return float(value)
    if isinstance(value, str) and _FLOAT_PATTERN.match(value.strip()):
        return float(value)
    return None


def _yaml_type(value: Any) -> str:
    if value is None:
        return "null"
    return {
        bool: "boolean",
        int: "integer",
        float: "number",
        str: "string",
        list: "list",
        dict: "mapping",
    }.get(type(value), type(value).__name__)


def read_trace_csv(path: str | os.PathLike) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Read and check one run's CSV.

    Arguments:
        path: the CSV file.

    Returns:
        `(t_s, channels)`: the time axis and a dict of every other column, float64, with NaN
        where a cell is empty.

    Raises:
        InputError: naming the file and the 1-based line (comments and header counted).
    """
    where = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as e:
        raise InputError(f"not UTF-8 text ({e.reason} at byte {e.start})", where=where) from None
    except OSError as e:
        raise InputError(f"cannot read: {e.strerror}", where=where) from None

    lines = text.splitlines()
    # Line numbers (1-based) of the lines that carry data: not comments, not blank.
    kept = [
        i for i, line in enumerate(lines, 1) if line.strip() and not line.lstrip().startswith("#")
    ]
    if not kept:
        raise InputError(
            "empty file: no header row; expected a header row "
            f"({', '.join(('t_s',) + REQUIRED_CHANNELS)}) and numeric rows",
            where=where,
        )
    header_line = kept[0]
    names = [_clean_name(cell) for cell in lines[header_line - 1].split(",")]
    if all(_FLOAT_PATTERN.match(name) for name in names):
        raise InputError(
            "the first line that is not a comment holds numbers; expected a header row naming "
            f"the columns ({', '.join(('t_s',) + REQUIRED_CHANNELS)}, ...)",
            where=f"{where}: line {header_line}",
        )
    missing = [name for name in ("t_s",) + REQUIRED_CHANNELS if name not in names]
    if len(missing) == 1 + len(REQUIRED_CHANNELS):
        # not a trace at all: say so without echoing what the file holds
        raise InputError(
            "not a trace CSV: the header row names none of"
            f" {', '.join(('t_s',) + REQUIRED_CHANNELS)}",
            where=f"{where}: line {header_line}",
        )
    for j, name in enumerate(names):
        if not name:
            raise InputError(
                f"column {j + 1} of the header has no name", where=f"{where}: line {header_line}"
            )
        if name in names[:j]:
            raise InputError(
                f"duplicate column name {name!r} (columns {names.index(name) + 1} and {j + 1})",
                where=f"{where}: line {header_line}",
            )
    if missing:
        raise InputError(
            f"missing required column{'s' if len(missing) > 1 else ''} {', '.join(missing)}; "
            f"columns present: {', '.join(names)}",
            where=f"{where}: line {header_line}",
        )

    line_no = np.asarray(kept[1:], dtype=np.int64)
    n, ncol = line_no.size, len(names)
    if n == 0:
        raise InputError(
            "no data rows after the header; expected at least 2 numeric rows", where=where
        )
    if n < 2:
        raise InputError(
            f"only 1 data row (line {line_no[0]}); expected at least 2 numeric rows", where=where
        )
    rows = [lines[k - 1] for k in kept[1:]]
    counts = np.fromiter((row.count(",") for row in rows), dtype=np.int64, count=n) + 1
    bad = np.flatnonzero(counts != ncol)
    if bad.size:
        k = int(bad[0])
        raise InputError(
            f"{counts[k]} fields, expected {ncol} like the header (line {header_line})",
            where=f"{where}: line {line_no[k]}",
        )

    cells = ",".join(rows).split(",")
    data = _parse_cells(cells, names, line_no, where).reshape(n, ncol)
    columns = {name: data[:, j] for j, name in enumerate(names)}
    _check_columns(columns, lambda k: f"{where}: line {line_no[k]}")
    t = columns.pop("t_s")
    return t, columns


def _clean_name(cell: str) -> str:
    name = cell.strip()
    if len(name) >= 2 and name[0] == name[-1] == '"':
        name = name[1:-1].strip()
    return name


def _parse_cells(cells: list[str], names: list[str], line_no: np.ndarray, where: str):
    try:
        return np.array(cells, dtype=np.float64)
    except ValueError:
        pass
    # Slow path, only when something is not a plain number: empty cells are missing samples.
    cells = [cell if cell.strip() else "nan" for cell in cells]
    try:
        return np.array(cells, dtype=np.float64)
    except ValueError:
        pass
    ncol = len(names)
    for k, cell in enumerate(cells):
        try:
            float(cell)
        except ValueError:
            row, col = divmod(k, ncol)
            raise InputError(
                f"column {names[col]!r}: {cell.strip()[:20]!r} is not a number; expected a decimal "
                "number (or an empty cell for a missing sample)",
                where=f"{where}: line {line_no[row]}",
            ) from None
    raise AssertionError("unreachable: numpy refused a cell that float() accepts")


def _check_columns(columns: Mapping[str, np.ndarray], at: Callable[[int], str]) -> None:
    """The checks shared by reading and writing; `at(k)` says where sample k lives."""
    for name, values in columns.items():
        inf = np.flatnonzero(np.isinf(values))
        if inf.size:
            k = int(inf[0])
            raise InputError(
                f"column {name!r} is {float(values[k])}; expected a finite number (or an empty "
                "cell for a missing sample)",
                where=at(k),
            )
    for name in ("t_s", "ram_m"):
        nan = np.flatnonzero(np.isnan(columns[name]))
        if nan.size:
            raise InputError(
                f"column {name!r} is empty or NaN; {name} may not have missing samples",
                where=at(int(nan[0])),
            )
    t = columns["t_s"]
    step = np.flatnonzero(np.diff(t) <= 0)
    if step.size:
        k = int(step[0])
        raise InputError(
            f"t_s goes from {float(t[k])!r} to {float(t[k + 1])!r}; "
            "expected t_s strictly increasing",
            where=at(k + 1),
        )
    for name, values in columns.items():
        if not name.endswith("_m") or np.all(np.isnan(values)):
            continue
        k = int(np.nanargmax(np.abs(values)))
        if abs(values[k]) > MAX_DISPLACEMENT_M:
            raise InputError(
                f"column {name!r} reaches {float(values[k])!r} m, which looks like millimetres "
                f"rather than metres (a rig displacement stays below {MAX_DISPLACEMENT_M} m); "
                "divide the column by 1000",
                where=at(k),
            )


# --------------------------------------------------------------------------------------------
# Writing


def write_dataset(
    path: str | os.PathLike,
    name: str,
    runs: Iterable[Run | Mapping[str, Any]],
    *,
    description: str,
    synthetic: bool,
    provenance: str,
    operating_height_m: float,
    overwrite: bool = False,
) -> Path:
    """Write a `pantojax-traces/1` dataset: `manifest.yaml` and one `<id>.csv` per run.

    The data are checked as `load_dataset` would check them, so a written dataset loads.
    Channels `head_rel_m` and `frame_m` that a run lacks are written as empty cells (missing
    samples); NaN is written as an empty cell. Values are written with `%.9g`.

    Arguments:
        path: the dataset folder to create.
        name: dataset name.
        runs: Run objects, or mappings with keys `id`, `frequency_hz`, `t_s`, `channels` and
            optionally `amplitude_m`, `notes`, `actual_frequency_hz`.
        description: free text.
        synthetic: True for generated data, False for measured or digitised data.
        provenance: where the numbers came from and how they were made.
        operating_height_m: static control-bar height the runs were taken at, m.
        overwrite: allow writing into an existing non-empty folder; its `manifest.yaml` and
            top-level CSVs are replaced, other files are left alone.

    Returns:
        The dataset folder.

    Raises:
        InputError: for bad arguments, data that would not load back, or an existing non-empty
            folder without `overwrite=True`.
    """
    root = Path(path)
    where = str(root)
    if not isinstance(name, str) or not name.strip():
        raise InputError(f"name: expected a non-empty string, got {name!r}", where=where)
    if not isinstance(synthetic, bool):
        raise InputError(f"synthetic: expected True or False, got {synthetic!r}", where=where)
    if not isinstance(provenance, str) or not provenance.strip():
        raise InputError(
            f"provenance: expected a non-empty string, got {provenance!r}", where=where
        )
    if not isinstance(description, str):
        raise InputError(f"description: expected a string, got {description!r}", where=where)
    height = _positive_number(operating_height_m, f"{where}: operating_height_m", "m")
    runs = [_as_run(run, where) for run in runs]
    if not runs:
        raise InputError("runs: expected at least one run", where=where)
    ids = [run.id for run in runs]
    for run in runs:
        if ids.count(run.id) > 1:
            raise InputError(f"duplicate run id {run.id!r}; run ids must be unique", where=where)

    # Everything is checked before the folder is touched, so a failure leaves nothing behind.
    tables = [_csv_columns(root / f"{run.id}.csv", run) for run in runs]
    _prepare_folder(root, overwrite)
    for run, columns in zip(runs, tables, strict=True):
        _write_run_csv(
            root / f"{run.id}.csv", run, columns, synthetic=synthetic, provenance=provenance
        )
    manifest = {
        "format": FORMAT,
        "name": name,
        "description": description,
        "synthetic": synthetic,
        "provenance": provenance,
        "operating_height_m": height,
        "runs": [_manifest_entry(run) for run in runs],
    }
    _write_manifest(root / "manifest.yaml", manifest)
    return root


def append_run(path: str | os.PathLike, run: Run | Mapping[str, Any], *, provenance: str) -> Path:
    """Add one run to an existing dataset, leaving its other CSVs untouched.

    Arguments:
        path: the dataset folder (or its manifest.yaml).
        run: the new run (a Run or a mapping as for `write_dataset`).
        provenance: how the new run was made; appended to the manifest's provenance when it
            is not already there, and written in the new CSV's comment line.

    Returns:
        The dataset folder.

    Raises:
        InputError: when the dataset does not load, the run id is taken, its CSV already
            exists, or the data would not load back.
    """
    dataset = load_dataset(path)
    root = dataset.root
    assert root is not None
    manifest_path = root / "manifest.yaml" if Path(path).is_dir() else Path(path)
    run = _as_run(run, str(root))
    if run.id in dataset.ids:
        raise InputError(
            f"run id {run.id!r} is already in this dataset (runs: {', '.join(dataset.ids)}); "
            "choose another run id",
            where=str(manifest_path),
        )
    csv_path = root / f"{run.id}.csv"
    if csv_path.exists():
        raise InputError("already exists; not overwriting it", where=str(csv_path))
    columns = _csv_columns(csv_path, run)
    _write_run_csv(csv_path, run, columns, synthetic=dataset.synthetic, provenance=provenance)
    manifest = _read_manifest(manifest_path)
    manifest["runs"].append(_manifest_entry(run))
    if provenance.strip() and provenance.strip() not in manifest["provenance"]:
        manifest["provenance"] = f"{manifest['provenance'].rstrip()}; {provenance.strip()}"
    _write_manifest(manifest_path, manifest)
    return root


def _as_run(run: Run | Mapping[str, Any], where: str) -> Run:
    if isinstance(run, Run):
        result = run
    elif isinstance(run, Mapping):
        missing = [key for key in ("id", "frequency_hz", "t_s", "channels") if key not in run]
        if missing:
            raise InputError(
                f"a run given as a mapping lacks {', '.join(missing)}; expected keys id, "
                "frequency_hz, t_s, channels (and optionally amplitude_m, notes, "
                "actual_frequency_hz)",
                where=where,
            )
        unknown = [str(key) for key in run if key not in {f.name for f in dataclasses.fields(Run)}]
        if unknown:
            raise InputError(f"unknown run key(s) {', '.join(unknown)}", where=where)
        result = Run(**{"file": None, "amplitude_m": None, **run})
    else:
        raise InputError(f"expected a Run or a mapping, got {type(run).__name__}", where=where)
    if not isinstance(result.id, str) or not _ID_PATTERN.match(result.id):
        raise InputError(
            f"run id {result.id!r} cannot name a file; expected letters, digits, '_', '-', '.'",
            where=where,
        )
    if "ram_m" not in result.channels:
        raise InputError(
            f"run {result.id!r} has no 'ram_m' channel (it has "
            f"{', '.join(result.channels) or 'none'}); ram_m is required",
            where=where,
        )
    return result


def _prepare_folder(root: Path, overwrite: bool) -> None:
    if root.exists() and not root.is_dir():
        raise InputError("exists and is not a folder; not overwriting it", where=str(root))
    if root.is_dir() and any(root.iterdir()):
        if not overwrite:
            raise InputError(
                "folder exists and is not empty; not writing into it (pass overwrite=True to "
                "replace its manifest and CSVs)",
                where=str(root),
            )
        for old in root.iterdir():
            if old.is_file() and (old.name == "manifest.yaml" or old.suffix.lower() == ".csv"):
                old.unlink()
    root.mkdir(parents=True, exist_ok=True)


def _csv_columns(csv_path: Path, run: Run) -> dict[str, np.ndarray]:
    """The columns a run's CSV will hold, checked as `load_dataset` will check them."""
    n = run.n_samples
    columns = {"t_s": run.t_s}
    for name in REQUIRED_CHANNELS:
        columns[name] = run.channels.get(name, np.full(n, np.nan))
    for name in OPTIONAL_CHANNELS + tuple(run.channels):
        if name in run.channels and name not in columns:
            columns[name] = run.channels[name]
    for name in columns:
        if not name or any(c in name for c in ',\n\r"#'):
            raise InputError(
                f"channel name {name!r} cannot be a CSV column name", where=str(csv_path)
            )
    _check_columns(columns, lambda k: f"{csv_path}: run {run.id!r}, sample {k}")
    return columns


def _write_run_csv(
    csv_path: Path, run: Run, columns: dict, *, synthetic: bool, provenance: str
) -> None:
    if synthetic:
        kind = "synthetic (generated, not measured)"
    else:
        kind = "not synthetic (measured or digitised)"
    short = " ".join(provenance.split())
    if len(short) > 160:
        short = short[:157] + "..."
    comment = f"# {FORMAT} run {run.id}: {kind} data; provenance: {short}"
    table = np.column_stack(list(columns.values()))
    buffer = io.StringIO()
    # Times get more digits so that a long record stays strictly increasing once written.
    fmt = ["%.12g"] + ["%.9g"] * (len(columns) - 1)
    np.savetxt(buffer, table, fmt=fmt, delimiter=",")
    # Only numbers and "nan" can appear in the body, so this turns NaN into empty cells.
    body = buffer.getvalue().replace("nan", "")
    with open(csv_path, "w", encoding="utf-8", newline="\n") as f:
        f.write(comment + "\n")
        f.write(",".join(columns) + "\n")
        f.write(body)


def _manifest_entry(run: Run) -> dict:
    entry: dict[str, Any] = {
        "id": run.id,
        "file": f"{run.id}.csv",
        "frequency_hz": float(run.frequency_hz),
    }
    if run.amplitude_m is not None:
        entry["amplitude_m"] = float(run.amplitude_m)
    if run.actual_frequency_hz is not None:
        entry["actual_frequency_hz"] = float(run.actual_frequency_hz)
    if run.notes:
        entry["notes"] = run.notes
    return entry


def _write_manifest(manifest_path: Path, manifest: dict) -> None:
    # A wide width keeps long provenance lines on one line, easier to read and to diff.
    text = yaml.safe_dump(manifest, sort_keys=False, allow_unicode=True, width=4096)
    manifest_path.write_text(text, encoding="utf-8")


# --------------------------------------------------------------------------------------------
# WebPlotDigitizer import


def import_webplotdigitizer(
    csv_paths_by_channel: Mapping[str, str | os.PathLike],
    *,
    run_id: str,
    frequency_hz: float,
    amplitude_m: float | None = None,
    sample_rate_hz: float,
    scale_m: float | Mapping[str, float] = 1.0,
    t_scale_s: float = 1.0,
    t_offset_s: float = 0.0,
    notes: str = "",
) -> Run:
    """Build a Run from WebPlotDigitizer point lists, one CSV (x,y) per channel.

    Points are sorted by x, points with the same x are averaged, and every channel is
    interpolated linearly onto one uniform time grid covering the span all channels share.

    Arguments:
        csv_paths_by_channel: channel name -> CSV export of its points; must include `ram_m`.
        run_id: the run's id.
        frequency_hz: nominal excitation frequency, Hz.
        amplitude_m: nominal ram amplitude, m, if known.
        sample_rate_hz: rate of the common time grid, Hz.
        scale_m: factor taking y to SI units (0.01 when digitised in cm, 0.001 in mm); one
            number for all channels, or a mapping channel -> factor (missing channels: 1).
        t_scale_s: factor taking x to seconds (0.001 when the axis is in ms).
        t_offset_s: added to the times after scaling (e.g. minus the first x to start at 0).
        notes: free text stored with the run.

    Returns:
        The Run (its `file` is None).

    Raises:
        InputError: naming the file and line for fewer than 2 points or a non-numeric value,
            and for `ram_m` missing or channels that do not overlap in time.
    """
    series = {}
    for channel, csv_path in csv_paths_by_channel.items():
        x, y = _read_wpd_single(Path(csv_path))
        series[channel] = (x, y, str(csv_path))
    return _build_run(
        series,
        run_id=run_id,
        frequency_hz=frequency_hz,
        amplitude_m=amplitude_m,
        sample_rate_hz=sample_rate_hz,
        scale_m=scale_m,
        t_scale_s=t_scale_s,
        t_offset_s=t_offset_s,
        notes=notes,
    )


def import_webplotdigitizer_multi(
    path: str | os.PathLike,
    mapping: Mapping[str, str],
    *,
    run_id: str,
    frequency_hz: float,
    amplitude_m: float | None = None,
    sample_rate_hz: float,
    scale_m: float | Mapping[str, float] = 1.0,
    t_scale_s: float = 1.0,
    t_offset_s: float = 0.0,
    notes: str = "",
) -> Run:
    """Build a Run from a WebPlotDigitizer "multiple datasets" CSV export.

    That export has a first row of dataset names, each spanning two columns
    (`ram,,head,,`), a second row `X,Y,X,Y`, then rows of x,y pairs, with empty cells where
    a series is shorter than the others. Resampling is as in `import_webplotdigitizer`.

    Arguments:
        path: the CSV export.
        mapping: series name (as in the first row) -> channel name; must map to `ram_m`.
        run_id, frequency_hz, amplitude_m, sample_rate_hz, scale_m, t_scale_s, t_offset_s,
            notes: as for `import_webplotdigitizer`.

    Returns:
        The Run (its `file` is None).

    Raises:
        InputError: naming the file and line for a malformed export, a series name not in
            it (listing those present), or as for `import_webplotdigitizer`.
    """
    where = str(path)
    all_series = _read_wpd_multi(Path(path))
    series = {}
    for name, channel in mapping.items():
        if name not in all_series:
            raise InputError(
                f"no series named {name!r}; series present: {', '.join(all_series)}",
                where=f"{where}: line 1",
            )
        if channel in series:
            raise InputError(f"two series map to channel {channel!r}", where=where)
        x, y = all_series[name]
        series[channel] = (x, y, f"{where} (series {name!r})")
    return _build_run(
        series,
        run_id=run_id,
        frequency_hz=frequency_hz,
        amplitude_m=amplitude_m,
        sample_rate_hz=sample_rate_hz,
        scale_m=scale_m,
        t_scale_s=t_scale_s,
        t_offset_s=t_offset_s,
        notes=notes,
    )


def _read_text_lines(path: Path) -> list[str]:
    try:
        return path.read_text(encoding="utf-8-sig").splitlines()
    except UnicodeDecodeError as e:
        raise InputError(
            f"not UTF-8 text ({e.reason} at byte {e.start})", where=str(path)
        ) from None
    except OSError as e:
        raise InputError(f"cannot read: {e.strerror}", where=str(path)) from None


def _split(line: str) -> list[str]:
    # WebPlotDigitizer writes commas; some locales and hand edits give ';' or tabs.
    sep = "," if "," in line else (";" if ";" in line else "\t")
    return [cell.strip() for cell in line.split(sep)]


def _read_wpd_single(path: Path) -> tuple[np.ndarray, np.ndarray]:
    where = str(path)
    xs, ys = [], []
    first = True
    for line_no, line in enumerate(_read_text_lines(path), 1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        cells = _split(line)
        while len(cells) > 2 and cells[-1] == "":
            cells.pop()
        if len(cells) != 2:
            raise InputError(
                f"{len(cells)} fields ({line.strip()!r}); expected two columns x,y",
                where=f"{where}: line {line_no}",
            )
        try:
            x, y = float(cells[0]), float(cells[1])
        except ValueError:
            if first:  # a header such as `x,y`
                first = False
                continue
            raise InputError(
                f"{line.strip()!r} is not a pair of numbers; expected x,y",
                where=f"{where}: line {line_no}",
            ) from None
        first = False
        if not (math.isfinite(x) and math.isfinite(y)):
            raise InputError(
                f"{line.strip()!r} is not finite; expected x,y numbers",
                where=f"{where}: line {line_no}",
            )
        xs.append(x)
        ys.append(y)
    return np.asarray(xs, dtype=np.float64), np.asarray(ys, dtype=np.float64)


def _read_wpd_multi(path: Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    where = str(path)
    numbered = [(k, line) for k, line in enumerate(_read_text_lines(path), 1) if line.strip()]
    if len(numbered) < 3:
        raise InputError(
            "expected a WebPlotDigitizer multiple-datasets export: a row of dataset names, a "
            "row X,Y,X,Y..., then rows of numbers",
            where=where,
        )
    (names_no, names_line), (xy_no, xy_line) = numbered[0], numbered[1]
    names_row, xy_row = _split(names_line), _split(xy_line)
    n_series = (max(len(names_row), len(xy_row)) + 1) // 2
    names_row += [""] * (2 * n_series - len(names_row))
    xy_row += [""] * (2 * n_series - len(xy_row))
    for j in range(n_series):
        if [cell.upper() for cell in xy_row[2 * j : 2 * j + 2]] != ["X", "Y"]:
            raise InputError(
                f"expected the second row to read X,Y,X,Y..., got {xy_line.strip()!r}",
                where=f"{where}: line {xy_no}",
            )
    names = [names_row[2 * j] for j in range(n_series)]
    for j, name in enumerate(names):
        if not name:
            raise InputError(
                f"dataset {j + 1} (columns {2 * j + 1}-{2 * j + 2}) has no name",
                where=f"{where}: line {names_no}",
            )
        if name in names[:j]:
            raise InputError(f"duplicate dataset name {name!r}", where=f"{where}: line {names_no}")

    points: list[tuple[list[float], list[float]]] = [([], []) for _ in names]
    for line_no, line in numbered[2:]:
        cells = _split(line)
        if len(cells) > 2 * n_series and any(cells[2 * n_series :]):
            raise InputError(
                f"{len(cells)} fields, expected at most {2 * n_series} (two per dataset)",
                where=f"{where}: line {line_no}",
            )
        cells += [""] * (2 * n_series - len(cells))
        for j, name in enumerate(names):
            cx, cy = cells[2 * j], cells[2 * j + 1]
            if not cx and not cy:
                continue
            try:
                x, y = float(cx), float(cy)
            except ValueError:
                raise InputError(
                    f"dataset {name!r}: ({cx!r}, {cy!r}) is not a pair of numbers; expected "
                    "x,y or two empty cells",
                    where=f"{where}: line {line_no}",
                ) from None
            if not (math.isfinite(x) and math.isfinite(y)):
                raise InputError(
                    f"dataset {name!r}: ({cx!r}, {cy!r}) is not finite",
                    where=f"{where}: line {line_no}",
                )
            points[j][0].append(x)
            points[j][1].append(y)
    return {
        name: (np.asarray(xs, dtype=np.float64), np.asarray(ys, dtype=np.float64))
        for name, (xs, ys) in zip(names, points, strict=True)
    }


def _build_run(
    series: Mapping[str, tuple[np.ndarray, np.ndarray, str]],
    *,
    run_id: str,
    frequency_hz: float,
    amplitude_m: float | None,
    sample_rate_hz: float,
    scale_m: float | Mapping[str, float],
    t_scale_s: float,
    t_offset_s: float,
    notes: str,
) -> Run:
    if "ram_m" not in series:
        raise InputError(
            f"no ram_m channel among {', '.join(series) or 'none'}; the ram (input) trace is "
            "required",
            where=f"run {run_id!r}",
        )
    rate = _positive_number(sample_rate_hz, "sample_rate_hz", "Hz")
    freq = _positive_number(frequency_hz, "frequency_hz", "Hz")
    t_scale = _positive_number(t_scale_s, "t_scale_s", "s per x unit")
    amp = None if amplitude_m is None else _positive_number(amplitude_m, "amplitude_m", "m")

    cleaned = {}
    for channel, (x, y, where) in series.items():
        scale = scale_m.get(channel, 1.0) if isinstance(scale_m, Mapping) else scale_m
        if _as_number(scale) is None or not math.isfinite(float(scale)) or float(scale) == 0:
            raise InputError(
                f"scale for {channel!r}: expected a non-zero number, got {scale!r}",
                where=f"run {run_id!r}",
            )
        ux, inverse = np.unique(x, return_inverse=True)  # sorted, duplicates merged
        if ux.size < 2:
            raise InputError(
                f"{ux.size} distinct point{'s' if ux.size != 1 else ''}; expected at least 2 "
                f"points for channel {channel!r}",
                where=where,
            )
        uy = np.bincount(inverse, weights=y) / np.bincount(inverse)
        uy = uy * float(scale)
        if channel.endswith("_m"):
            peak = float(np.max(np.abs(uy)))
            if peak > MAX_DISPLACEMENT_M:
                raise InputError(
                    f"channel {channel!r} reaches {peak:.6g} m after scaling by {scale}, which "
                    "looks like millimetres rather than metres; divide by 1000 (scale 0.001)",
                    where=where,
                )
        cleaned[channel] = (ux * t_scale + t_offset_s, uy, where)

    start = max(t[0] for t, _, _ in cleaned.values())
    stop = min(t[-1] for t, _, _ in cleaned.values())
    if stop <= start:
        spans = "; ".join(
            f"{channel} {t[0]:.6g}..{t[-1]:.6g} s" for channel, (t, _, _) in cleaned.items()
        )
        raise InputError(
            f"channels do not overlap in time ({spans}); expected traces of the same run",
            where=f"run {run_id!r}",
        )
    # The small tolerance keeps a grid point that lands on `stop` up to rounding.
    n = int(math.floor((stop - start) * rate + 1e-9)) + 1
    if n < 2:
        raise InputError(
            f"channels overlap only {stop - start:.6g} s, less than one sample at {rate:g} Hz",
            where=f"run {run_id!r}",
        )
    t = start + np.arange(n) / rate
    channels = {channel: np.interp(t, tc, yc) for channel, (tc, yc, _) in cleaned.items()}
    return Run(
        id=run_id,
        file=None,
        frequency_hz=freq,
        amplitude_m=amp,
        t_s=t,
        channels=channels,
        notes=notes,
    )
