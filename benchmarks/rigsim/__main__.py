"""python -m benchmarks.rigsim: write one benchmark case's dataset (see the package doc)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from . import _make
from ._cases import cases
from ._make import write_cases


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.rigsim", description=__doc__)
    p.add_argument("--list", action="store_true", help="list the case names and exit")
    p.add_argument("--write-case", metavar="CASE", help="the case to write")
    p.add_argument("--out", metavar="DIR", help="new dataset folder (must not exist or be empty)")
    p.add_argument("--seed-offset", type=int, default=0, metavar="N", help="a fresh draw")
    p.add_argument("--nulls", type=int, default=6, metavar="N", help="null cases in the list")
    v = p.add_argument_group(
        "variants", "the case recorded otherwise (for datasets unlike the benchmark's own)"
    )
    v.add_argument("--height", type=float, metavar="M", help="operating height, m")
    v.add_argument("--amplitude-m", type=float, metavar="M",
                   help=f"ram amplitude, m (default {_make.AMPLITUDE_M:g})")
    v.add_argument("--rate-hz", type=float, metavar="HZ",
                   help=f"recording rate, Hz: a divisor of {_make.OUT_RATE_HZ:g}"
                   f" (default {_make.RATE_HZ:g})")
    v.add_argument("--duration-s", type=float, metavar="S",
                   help=f"recorded length of each run, s (default {_make.DURATION_S:g})")
    v.add_argument("--frequencies", type=float, nargs="+", metavar="HZ",
                   help=f"nominal run frequencies, Hz (default {' '.join(map(str, _make.FREQS))})")
    v.add_argument("--test-hz", type=float, nargs="+", metavar="HZ",
                   help="the held-out runs of the case's diagnose.yaml (default: those of"
                   f" {' '.join(map(str, _make.TEST_HZ))} among the frequencies, else every"
                   " second run)")  # fmt: skip
    args = p.parse_args(argv)
    todo = cases(nulls=args.nulls, seed_offset=args.seed_offset)
    for c in todo:
        c["seed0"] = c["seed"] - args.seed_offset
    if args.list:
        for c in todo:
            print(f"{c['name']:<40} {c['group']:<9} {c['effects']}")
        return 0
    if not args.write_case or not args.out:
        p.error("give --write-case CASE and --out DIR (or --list)")
    match = [c for c in todo if c["name"] == args.write_case]
    if not match:
        print(
            f"error: --write-case {args.write_case!r}: no such case (see --list)", file=sys.stderr
        )
        return 2
    out = Path(args.out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        print(
            f"error: --out {out}: exists and is not an empty folder; not overwriting it",
            file=sys.stderr,
        )
        return 2
    case, bad = dict(match[0]), _variant(args)
    if bad:
        print(f"error: {bad}", file=sys.stderr)
        return 2
    if args.height is not None:
        case["height"] = args.height
    case["variant"] = "".join(  # for the provenance's rebuild command
        f" --{k.replace('_', '-')} " + " ".join(f"{x:g}" for x in np.atleast_1d(v))
        for k, v in vars(args).items()
        if k in ("height", "amplitude_m", "rate_hz", "duration_s", "frequencies", "test_hz")
        and v is not None
    )
    res = write_cases([case], out.parent, folders=[out])[0]
    each = res["detectability_each"]
    print(
        f"wrote {res['folder']} (D = {res['detectability']:.1f}{f', each {each}' if each else ''})"
    )
    print(f"diagnose it: python -m fit diagnose --config {res['folder'] / 'diagnose.yaml'}")
    return 0


def _variant(args) -> str | None:
    """Set the recording's constants in `_make` from the variant options; the error, if
    any (one line)."""
    ratio = _make.OUT_RATE_HZ / args.rate_hz if args.rate_hz else 1.0
    checks = (
        (args.height, lambda x: 0.5 < x < 4.0, "--height must lie in (0.5, 4) m"),
        (args.amplitude_m, lambda x: 0 < x <= 0.05, "--amplitude-m must lie in (0, 0.05] m"),
        (args.rate_hz, lambda x: x > 0 and abs(ratio - round(ratio)) < 1e-9,
         f"--rate-hz must divide {_make.OUT_RATE_HZ:g} Hz (e.g. 250, 500, 1000, 2000)"),
        (args.duration_s, lambda x: 0 < x <= 60, "--duration-s must lie in (0, 60] s"),
    )  # fmt: skip
    for value, ok, msg in checks:
        if value is not None and not ok(value):
            return f"{msg}, got {value:g}"
    freqs = tuple(args.frequencies or _make.FREQS)
    rate = args.rate_hz or _make.RATE_HZ
    if any(not 0 < f < rate / 2 for f in freqs):
        return f"--frequencies must lie in (0, {rate / 2:g}) Hz (below half the rate)"
    test = tuple(args.test_hz or [f for f in _make.TEST_HZ if f in freqs] or freqs[1::2])
    if not set(test) <= set(freqs) or set(test) == set(freqs):
        return "--test-hz must name some of the frequencies, not all of them"
    for name, value in (("AMPLITUDE_M", args.amplitude_m), ("RATE_HZ", args.rate_hz),
                        ("DURATION_S", args.duration_s)):  # fmt: skip
        if value is not None:
            setattr(_make, name, float(value))
    _make.FREQS, _make.TEST_HZ = freqs, test
    return None


if __name__ == "__main__":
    sys.exit(main())
