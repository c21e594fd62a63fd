"""`python -m pantojax COMMAND`: the model's own commands (each with --help and --json)."""

import sys

from .cli import main

if __name__ == "__main__":
    from .cli import command_runtime

    command_runtime()  # a command's own process: the persistent compilation cache
    sys.exit(main())
