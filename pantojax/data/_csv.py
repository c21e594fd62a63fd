"""Trace CSVs, both ways: one run's CSV read and checked (`read_trace_csv`), a recorded ram
trace read for a simulation (`read_ram_trace`), and a run written in the dataset's layout
(`write_trace_csv`)."""

from __future__ import annotations

import io
import math
import os
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path

import numpy as np

from .._errors import InputError
from .._output import atomic_write
from ._types import (
    _FLOAT_PATTERN,
    FORMAT,
    MAX_DISPLACEMENT_M,
    OPTIONAL_CHANNELS,
    REQUIRED_CHANNELS,
    Run,
)

# The columns the dataset format names; any other is kept and ignored.
_KNOWN = frozenset(("t_s", *REQUIRED_CHANNELS, *OPTIONAL_CHANNELS))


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
        _unnamed_header(lines[header_line - 1], names, ("t_s",) + REQUIRED_CHANNELS,
                        f"{where}: line {header_line}", "a trace CSV")
    for j, name in enumerate(names):
        if not name:
            trailing = " (the header ends with a comma)" if j == len(names) - 1 else ""
            raise InputError(
                f"column {j + 1} of the header has no name{trailing}",
                where=f"{where}: line {header_line}",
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


def read_ram_trace(path: str, *, stroke_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(t_s, ram_m) from a CSV with a header row naming at least t_s and ram_m, every |ram_m|
    within the ram's `stroke_m`.

    Raises:
        InputError: naming the file and line.
    """
    try:
        lines = Path(path).read_text(encoding="utf-8-sig").splitlines()
    except UnicodeDecodeError as e:
        raise InputError(f"not UTF-8 text ({e.reason} at byte {e.start})", where=path) from None
    except OSError as e:
        raise InputError(f"cannot read: {e.strerror or e}", where=path) from None
    rows = [(i, ln) for i, ln in enumerate(lines, 1) if ln.strip() and not ln.startswith("#")]
    if not rows:
        raise InputError("no header row; expected columns t_s and ram_m", where=path)
    hline, header = rows[0]
    names = [c.strip().strip('"') for c in header.split(",")]
    missing = [c for c in ("t_s", "ram_m") if c not in names]
    if len(missing) == 2:  # not a trace: say so without echoing what the file holds
        _unnamed_header(header, names, ("t_s", "ram_m"), f"{path}: line {hline}",
                        "a ram trace")
    if missing:
        raise InputError(
            f"missing column {', '.join(missing)} (columns:"
            f" {', '.join(_excerpt(n) for n in names)})",
            where=f"{path}: line {hline}",
        )
    jt, jr = names.index("t_s"), names.index("ram_m")
    t, r = [], []
    for i, ln in rows[1:]:
        cells = ln.split(",")
        if len(cells) != len(names):
            raise InputError(
                f"{len(cells)} fields, expected {len(names)} like the header",
                where=f"{path}: line {i}",
            )
        try:
            ti, ri = float(cells[jt]), float(cells[jr])
        except ValueError:
            raise InputError(
                f"t_s and ram_m must be numbers, got {_excerpt(cells[jt])},"
                f" {_excerpt(cells[jr])}",
                where=f"{path}: line {i}",
            ) from None
        if not (math.isfinite(ti) and math.isfinite(ri)):
            raise InputError("t_s and ram_m must be finite", where=f"{path}: line {i}")
        if t and not ti > t[-1]:
            raise InputError(
                f"t_s must increase strictly, got {ti!r} after {t[-1]!r}", where=f"{path}: line {i}"
            )
        if abs(ri) > stroke_m:
            raise InputError(
                f"ram_m = {ri!r} m is beyond the ram's {stroke_m:g} m stroke",
                where=f"{path}: line {i}",
            )
        t.append(ti)
        r.append(ri)
    if len(t) < 4:
        raise InputError(f"only {len(t)} samples; expected at least 4", where=path)
    return np.asarray(t), np.asarray(r)


def _excerpt(text: str, n: int = 20) -> str:
    """A bad cell or line quoted for an error message, cut to `n` characters, so that an
    error never prints more than a fragment of a file that may not be a trace at all."""
    text = text.strip()
    return repr(text) if len(text) <= n else repr(text[:n]) + "..."


def _unnamed_header(header: str, names: list, required: tuple, where: str, what: str):
    """The InputError for a header row that names none of `required`: columns separated
    otherwise than by commas, names in other letter case or with units, or not such a
    file at all (then without echoing what it holds)."""
    for sep, how in ((";", "semicolons"), ("\t", "tabs"), (None, "spaces")):
        if sep is None and "," in header:
            continue  # 't_s [s],ram_m [m]': units, not spaces, between the commas
        if "t_s" in [_clean_name(c) for c in header.split(sep)]:
            raise InputError(
                f"the columns are separated by {how}; {what} separates them by"
                " commas (and writes decimals with a point)",
                where=where,
            )
    if set(required) <= {_loose_name(n) for n in names}:
        raise InputError(
            "the header names the columns only in other letter case or with units;"
            f" write them exactly as {', '.join(required)} (the units are fixed: seconds"
            " and metres)",
            where=where,
        )
    raise InputError(f"not {what}: the header row names none of {', '.join(required)}",
                     where=where)


def _loose_name(name: str) -> str:
    """A column name lower-cased, with a trailing unit ('t_s [s]', 'ram_m (m)') cut off."""
    for mark in ("[", "("):
        name = name.split(mark)[0]
    return name.strip().lower()


def _clean_name(cell: str) -> str:
    name = cell.strip()
    if len(name) >= 2 and name[0] == name[-1] == '"':
        name = name[1:-1].strip()
    return name


def _parse_cells(cells: list[str], names: list[str], line_no: np.ndarray, where: str):
    # Python's float reads "1_0" as 10: a digit separator is no decimal number, so such a
    # cell takes the cell-by-cell path below, which names it
    plain = not any("_" in cell for cell in cells)
    if plain:
        try:
            return np.array(cells, dtype=np.float64)
        except ValueError:
            pass
    # Slow path, only when something is not a plain number: empty cells are missing samples.
    cells = [cell if cell.strip() else "nan" for cell in cells]
    if plain:
        try:
            return np.array(cells, dtype=np.float64)
        except ValueError:
            pass
    ncol = len(names)
    out = np.empty(len(cells))
    for k, cell in enumerate(cells):
        try:
            if "_" in cell:
                raise ValueError(cell)
            out[k] = float(cell)
        except ValueError:
            row, col = divmod(k, ncol)
            if names[col] not in _KNOWN:  # an unknown column is kept and not judged
                out[k] = np.nan
                continue
            raise InputError(
                f"column {names[col]!r}: {_excerpt(cell)} is not a number; expected a decimal "
                "number (or an empty cell for a missing sample)",
                where=f"{where}: line {line_no[row]}",
            ) from None
    return out


def _check_columns(columns: Mapping[str, np.ndarray], at: Callable[[int], str]) -> None:
    """The checks shared by reading and writing; `at(k)` says where sample k lives. Columns
    the format does not name are kept as they are, not judged (their cells that are not
    numbers read as NaN)."""
    columns = {k: v for k, v in columns.items() if k in _KNOWN}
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
            over = int(np.sum(np.abs(values) > MAX_DISPLACEMENT_M))
            if values.size >= 100 and over <= max(1, 0.001 * values.size):
                raise InputError(  # one wild sample among plausible ones: not a unit
                    f"column {name!r} has a sample of {float(values[k])!r} m while all but"
                    f" {over} of its {values.size} samples stay below {MAX_DISPLACEMENT_M} m:"
                    " a glitch in the record? Blank the cell (a missing sample) or correct it",
                    where=at(k),
                )
            raise InputError(
                f"column {name!r} reaches {float(values[k])!r} m, which looks like millimetres "
                f"rather than metres (a rig displacement stays below {MAX_DISPLACEMENT_M} m); "
                "divide the column by 1000",
                where=at(k),
            )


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
    write_trace_csv(csv_path, columns, [f"{FORMAT} run {run.id}: {kind} data; provenance: {short}"])


def write_trace_csv(path, columns: Mapping[str, np.ndarray], comments: Iterable[str]) -> None:
    """One run in the dataset's CSV layout, atomically: a `# ` line per comment, the header
    row (the column names, `t_s` first), then the samples; times with 12 significant digits
    (so a long record stays strictly increasing once written), channels with 9, and NaN as an
    empty cell (a missing sample)."""
    table = np.column_stack(list(columns.values()))
    buffer = io.StringIO()
    fmt = ["%.12g"] + ["%.9g"] * (len(columns) - 1)
    np.savetxt(buffer, table, fmt=fmt, delimiter=",")
    # Only numbers and "nan" can appear in the body, so this turns NaN into empty cells.
    body = buffer.getvalue().replace("nan", "")
    head = "".join(f"# {c}\n" for c in comments) + ",".join(columns) + "\n"
    atomic_write(path, head + body)
