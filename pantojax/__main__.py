"""`python -m pantojax COMMAND`: the model's own commands (each with --help and --json)."""

import sys

from .cli import main

if __name__ == "__main__":
    sys.exit(main())
