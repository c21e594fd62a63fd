"""python -m benchmarks.rigsim: write one benchmark case's dataset (see the package doc)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ._cases import cases
from ._make import write_cases


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.rigsim", description=__doc__)
    p.add_argument("--list", action="store_true", help="list the case names and exit")
    p.add_argument("--write-case", metavar="CASE", help="the case to write")
    p.add_argument("--out", metavar="DIR", help="new dataset folder (must not exist or be empty)")
    p.add_argument("--seed-offset", type=int, default=0, metavar="N", help="a fresh draw")
    p.add_argument("--nulls", type=int, default=6, metavar="N", help="null cases in the list")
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
    res = write_cases([match[0]], out.parent, folders=[out])[0]
    each = res["detectability_each"]
    print(
        f"wrote {res['folder']} (D = {res['detectability']:.1f}{f', each {each}' if each else ''})"
    )
    print(f"diagnose it: python -m fit diagnose --config {res['folder'] / 'diagnose.yaml'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
