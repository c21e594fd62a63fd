"""Loading a dataset folder: the manifest checked key by key, every run's CSV read."""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

from .._errors import InputError
from .._yaml import parse_yaml, read_text_utf8
from ._csv import (
    read_trace_csv,
)
from ._types import (
    _FLOAT_PATTERN,
    FORMAT,
    REQUIRED_MANIFEST_KEYS,
    RUN_KEYS,
    Dataset,
    Run,
)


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
        if path.suffix.lower() not in (".yaml", ".yml"):
            raise InputError("is a file, not a dataset; expected a dataset folder or its"
                             " manifest.yaml", where=str(path))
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
        run_id = _check_run_keys(raw, f"{where}: runs[{i}]")
        at = f"{where}: runs[{i}] (id {run_id})"
        if run_id in seen_ids:
            raise InputError(
                f"duplicate run id {run_id!r}, already used by runs[{seen_ids[run_id]}]; "
                "run ids must be unique",
                where=f"{where}: runs[{i}].id",
            )
        seen_ids[run_id] = i
        file = raw["file"]
        csv_path = _run_file(file, root, f"{at}.file")
        key = csv_path.resolve()
        if key in seen_files:
            raise InputError(
                f"file {file!r} is already used by run {seen_files[key]!r}; "
                "each run needs its own CSV",
                where=f"{at}.file",
            )
        seen_files[key] = run_id
        entries.append(_run_entry(raw, run_id, csv_path, at))
    return entries


def _check_run_keys(raw: Any, at: str) -> str:
    """A run entry's keys (none unknown, none missing); returns its id."""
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
    return run_id


def _run_file(file: Any, root: Path, where: str) -> Path:
    """A run's `file:`: a relative name of a CSV that exists inside the dataset folder."""
    if not isinstance(file, str) or not file.strip():
        raise InputError(
            f"expected a file name relative to the dataset folder, got {file!r}", where=where
        )
    if Path(file).is_absolute():
        raise InputError(
            f"{file!r} is an absolute path; expected a file name relative to the dataset folder",
            where=where,
        )
    if "\0" in file:
        raise InputError(f"{file!r} holds a NUL character; expected a file name", where=where)
    csv_path = root / file
    try:
        inside = csv_path.resolve().is_relative_to(root.resolve())
    except (OSError, ValueError, RuntimeError) as e:  # a link loop, a name the OS refuses
        raise InputError(f"{file!r} cannot be resolved ({e}); expected the run's CSV",
                         where=where) from None
    if not inside:
        raise InputError(
            f"{file!r} resolves outside the dataset folder (after following links);"
            " expected a file inside it",
            where=where,
        )
    if csv_path.is_dir():
        raise InputError(f"file {file!r} is a folder ({csv_path}); expected the run's CSV",
                         where=where)
    if not csv_path.is_file():
        raise InputError(
            f"file {file!r} not found (looked for {csv_path}); expected the run's CSV in "
            "the dataset folder",
            where=where,
        )
    return csv_path


def _run_entry(raw: dict, run_id: str, csv_path: Path, at: str) -> dict:
    """The checked numbers and notes of one run entry."""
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
    return entry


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
