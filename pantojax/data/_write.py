"""Writing a dataset folder (`write_dataset`) or adding a run to one (`append_run`)."""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import yaml

from .._errors import InputError
from ._csv import (
    _csv_columns,
    _write_run_csv,
)
from ._read import (
    _positive_number,
    _read_manifest,
    load_dataset,
)
from ._types import (
    _ID_PATTERN,
    FORMAT,
    Run,
)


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
