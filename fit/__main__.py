"""`python -m fit --config bs129.yaml` (the fit), `python -m fit diagnose ...` and
`python -m fit design ...`."""

import argparse
import sys

from pantojax.cli import Parser, guarded


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)

    def body():
        if argv and argv[0] == "diagnose":
            from .diagnose import command as cmd

            p = Parser(prog="python -m fit diagnose", description=cmd.HELP)
            cmd.build(p)
            return cmd.run(p.parse_args(argv[1:]))
        if argv and argv[0] == "design":
            from .design import _cmd as cmd

            p = Parser(prog="python -m fit design", description=cmd.HELP)
            cmd.build(p)
            return cmd.run(p.parse_args(argv[1:]))
        from . import _job as cmd

        p = Parser(
            prog="python -m fit",
            description="Fit the configured parameters (default K_h, B_h, BRKWY, K_f, m_red) to"
            " a trace dataset and write a results folder. Also: `python -m fit diagnose --help`.",
            formatter_class=argparse.ArgumentDefaultsHelpFormatter,
        )
        cmd.build_parser(p)
        return cmd.run(p.parse_args(argv))

    return guarded(body)


if __name__ == "__main__":
    from pantojax.cli import command_runtime

    command_runtime()  # a command's own process: the persistent compilation cache
    sys.exit(main())
