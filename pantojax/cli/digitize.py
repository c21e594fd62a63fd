"""`python -m pantojax.digitize`: turn WebPlotDigitizer exports into a trace dataset.

Published rig traces often exist only as figures; this makes their digitised points a dataset
that says, in its manifest and in every CSV, that the numbers were read off a plot.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Sequence
from pathlib import Path

from .._errors import InputError
from ..data import (
    append_run,
    import_webplotdigitizer,
    import_webplotdigitizer_multi,
    load_dataset,
    write_dataset,
)
from ..data._types import OPTIONAL_CHANNELS, REQUIRED_CHANNELS
from ._parser import Parser, guarded

_EPILOG = """\
examples:
  python -m pantojax.digitize --out datasets/paper-fig7 --run-id f06 --frequency 6 \\
      --sample-rate 500 --operating-height 2.0 --scale 0.01 \\
      --channel ram_m=ram.csv --channel head_rel_m=head.csv --channel frame_m=frame.csv
  python -m pantojax.digitize --out datasets/paper-fig7 --append --run-id f10 --frequency 10 \\
      --sample-rate 500 --multi fig7b.csv --series ram=ram_m --series frame=frame_m

Channels not given (head_rel_m, frame_m) are written as empty cells: missing samples.
"""


def _pair(text: str, what: str) -> tuple[str, str]:
    key, sep, value = text.partition("=")
    if not sep or not key.strip() or not value.strip():
        raise InputError(f"{what} {text!r}: expected NAME=VALUE")
    return key.strip(), value.strip()


_CHANNELS = (*REQUIRED_CHANNELS, *OPTIONAL_CHANNELS)


def _channel(name: str, what: str) -> str:
    """A channel name the dataset format knows, or one error naming the option."""
    if name not in _CHANNELS:
        raise InputError(f"{name!r} is not a channel; expected one of {', '.join(_CHANNELS)}",
                         where=what)
    return name


def _parser() -> argparse.ArgumentParser:
    parser = Parser(
        prog="python -m pantojax.digitize",
        description="Build a pantojax-traces/1 dataset (synthetic: false) from WebPlotDigitizer "
        "CSV exports, resampled onto a uniform time grid.",
        epilog=_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--out", required=True, help="dataset folder to create (or append to)")
    parser.add_argument("--run-id", required=True, help="run id, e.g. f06")
    parser.add_argument(
        "--frequency", required=True, type=float, help="nominal excitation frequency, Hz"
    )
    parser.add_argument("--amplitude", type=float, help="nominal ram amplitude, m")
    parser.add_argument(
        "--sample-rate", required=True, type=float, help="rate of the resampled time grid, Hz"
    )
    parser.add_argument(
        "--channel",
        action="append",
        default=[],
        metavar="CHANNEL=FILE",
        help="a channel and its single-dataset export (x,y); repeat; ram_m is required",
    )
    parser.add_argument(
        "--multi", metavar="FILE", help="a multiple-datasets export holding several series"
    )
    parser.add_argument(
        "--series",
        action="append",
        default=[],
        metavar="SERIES=CHANNEL",
        help="with --multi: which series is which channel; repeat",
    )
    parser.add_argument(
        "--scale",
        type=float,
        default=1.0,
        help="factor taking the digitised y values to metres (0.01 for cm, 0.001 for mm)",
    )
    parser.add_argument(
        "--t-scale",
        type=float,
        default=1.0,
        help="factor taking the digitised x values to seconds (0.001 for ms)",
    )
    parser.add_argument(
        "--t-offset", type=float, default=0.0, help="seconds added to every time after scaling"
    )
    parser.add_argument(
        "--operating-height",
        type=float,
        help="static control-bar height of the runs, m (required for a new dataset)",
    )
    parser.add_argument("--name", help="dataset name (default: the --out folder's name)")
    parser.add_argument("--description", default="", help="dataset description")
    parser.add_argument(
        "--provenance",
        metavar="TEXT",
        help="the source, e.g. 'Fig. 7 of Smith et al. 2019'; goes into the provenance line "
        "'digitised with WebPlotDigitizer from TEXT'",
    )
    parser.add_argument("--notes", default="", help="free text stored with the run")
    parser.add_argument(
        "--append", action="store_true", help="add the run to an existing dataset at --out"
    )
    parser.add_argument(
        "--overwrite",
        action="store_true",
        help="replace the manifest and CSVs of an existing dataset at --out",
    )
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command.

    Arguments:
        argv: the arguments, without the program name (default: `sys.argv[1:]`).

    Returns:
        The exit status: 0 on success, 2 on bad input (after one line `error: ...` on stderr).
    """
    return guarded(lambda: _run(_parser().parse_args(argv)))


def _run(args: argparse.Namespace) -> int:
    if args.append and args.overwrite:
        raise InputError("--append and --overwrite exclude each other")
    if bool(args.channel) == bool(args.multi):
        raise InputError("give either --channel CHANNEL=FILE ... or --multi FILE --series ...")
    _check_out(args)
    if not (math.isfinite(args.sample_rate) and args.sample_rate > 0):
        raise InputError(f"{args.sample_rate:g}: expected a rate > 0, Hz", where="--sample-rate")
    options = dict(
        run_id=args.run_id,
        frequency_hz=args.frequency,
        amplitude_m=args.amplitude,
        sample_rate_hz=args.sample_rate,
        scale_m=args.scale,
        t_scale_s=args.t_scale,
        t_offset_s=args.t_offset,
    )
    if args.multi:
        if not args.series:
            raise InputError("--multi needs --series SERIES=CHANNEL (at least the ram_m one)")
        mapping = {}
        for text in args.series:
            series, channel = _pair(text, "--series")
            mapping[series] = _channel(channel, "--series")
        files = Path(args.multi).name
        run = import_webplotdigitizer_multi(
            args.multi,
            mapping,
            notes=_notes(args, f"{files} ({_describe({c: n for n, c in mapping.items()})})"),
            **options,
        )
    else:
        paths = {}
        for text in args.channel:
            channel, file = _pair(text, "--channel")
            _channel(channel, "--channel")
            if channel in paths:
                raise InputError(f"--channel {channel} given twice")
            paths[channel] = file
        files = ", ".join(Path(file).name for file in paths.values())
        by_file = {channel: Path(file).name for channel, file in paths.items()}
        run = import_webplotdigitizer(paths, notes=_notes(args, _describe(by_file)), **options)

    source = args.provenance or f"the point lists {files}"
    provenance = (
        f"digitised with WebPlotDigitizer from {source}; run {args.run_id} resampled at "
        f"{args.sample_rate:g} Hz (y scaled by {args.scale:g} to m)"
    )
    if args.append:
        if load_dataset(args.out).synthetic:
            raise InputError(
                "the dataset is marked synthetic: true; digitised runs belong in a dataset "
                "with synthetic: false",
                where=args.out,
            )
        append_run(args.out, run, provenance=provenance)
    else:
        if args.operating_height is None:
            raise InputError(
                "--operating-height is required for a new dataset: the static control-bar "
                "height the runs were taken at, m"
            )
        write_dataset(
            args.out,
            args.name or Path(args.out).resolve().name,
            [run],
            description=args.description,
            synthetic=False,
            provenance=provenance,
            operating_height_m=args.operating_height,
            overwrite=args.overwrite,
        )
    return 0


def _check_out(args: argparse.Namespace) -> None:
    """The output folder, before any point list is read: a new dataset is not written into
    a folder that holds files unless --overwrite; --append needs a dataset there."""
    out = Path(args.out)
    if args.append:
        if not (out / "manifest.yaml").is_file():
            raise InputError("dataset not found to append to (no manifest.yaml); leave out"
                             " --append to start one", where=args.out)
        return
    if out.exists() and not out.is_dir():
        raise InputError("exists and is not a folder; not overwriting it", where=args.out)
    if out.is_dir() and any(out.iterdir()) and not args.overwrite:
        raise InputError("folder exists and is not empty; not writing into it (--overwrite"
                         " replaces its manifest and CSVs, --append adds a run)",
                         where=args.out)


def _describe(mapping: dict[str, str]) -> str:
    return ", ".join(f"{key} <- {value}" for key, value in mapping.items())


def _notes(args: argparse.Namespace, sources: str) -> str:
    text = f"digitised: {sources}"
    return f"{args.notes.strip()}; {text}" if args.notes.strip() else text

