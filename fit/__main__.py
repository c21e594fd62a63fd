"""`python -m fit --config bs129.yaml` (the fit) and `python -m fit diagnose ...`."""

import argparse
import sys

from pantojax._cli import _Parser
from pantojax._errors import InputError


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        if argv and argv[0] == "diagnose":
            from . import _diagnose_cmd as cmd

            p = _Parser(prog="python -m fit diagnose", description=cmd.HELP)
            cmd.build(p)
            args = p.parse_args(argv[1:])
        else:
            from . import _job as cmd

            p = _Parser(
                prog="python -m fit",
                description="Fit the configured parameters (default K_h, B_h, BRKWY, K_f,"
                " m_red) to a trace dataset and write a results folder. Also:"
                " `python -m fit diagnose --help`.",
                formatter_class=argparse.ArgumentDefaultsHelpFormatter,
            )
            cmd.build_parser(p)
            args = p.parse_args(argv)
        return int(cmd.run(args) or 0)
    except InputError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
