"""`python -m pantojax COMMAND`: the model's own commands (each with --help and --json)."""

import sys

from ._commands import COMMANDS
from .cli import run_main


def main(argv=None) -> int:
    return run_main(
        "python -m pantojax",
        "The BS129 pantograph model: static curve, linearised parameters, simulations, studies.",
        COMMANDS,
        argv,
    )


if __name__ == "__main__":
    sys.exit(main())
