"""WebPlotDigitizer import: digitised points of old strip charts, resampled onto a uniform
time grid, become a `Run` whose notes and CSV say that the numbers were read off a plot."""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from .._errors import InputError
from ._csv import (
    _excerpt,
)
from ._read import (
    _as_number,
    _positive_number,
)
from ._types import (
    MAX_DISPLACEMENT_M,
    Run,
)

# The most samples per channel a digitised run is resampled to (10 minutes at 10 kHz).
MAX_SAMPLES = 6_000_000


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
        run_id, frequency_hz, amplitude_m, sample_rate_hz, scale_m, t_scale_s, t_offset_s, notes: as
            for `import_webplotdigitizer`.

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
                f"{len(cells)} fields ({_excerpt(line)}); expected two columns x,y",
                where=f"{where}: line {line_no}",
            )
        try:
            x, y = float(cells[0]), float(cells[1])
        except ValueError:
            if first:  # a header such as `x,y`
                first = False
                continue
            raise InputError(
                f"{_excerpt(line)} is not a pair of numbers; expected x,y",
                where=f"{where}: line {line_no}",
            ) from None
        first = False
        if not (math.isfinite(x) and math.isfinite(y)):
            raise InputError(
                f"{_excerpt(line)} is not finite; expected x,y numbers",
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
                f"expected the second row to read X,Y,X,Y..., got {_excerpt(xy_line)}",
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
                    f"dataset {name!r}: ({_excerpt(cx)}, {_excerpt(cy)}) is not a pair of"
                    " numbers; expected x,y or two empty cells",
                    where=f"{where}: line {line_no}",
                ) from None
            if not (math.isfinite(x) and math.isfinite(y)):
                raise InputError(
                    f"dataset {name!r}: ({_excerpt(cx)}, {_excerpt(cy)}) is not finite",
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
    if n > MAX_SAMPLES:
        raise InputError(
            f"{rate:g} Hz over the {stop - start:.6g} s the channels share makes {n:.3g}"
            f" samples per channel, more than {MAX_SAMPLES:.0e}: a lower sample rate (a"
            " digitised curve holds a few hundred points)",
            where=f"run {run_id!r}",
        )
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
