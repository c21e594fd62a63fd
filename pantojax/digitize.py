"""`python -m pantojax.digitize`: turn WebPlotDigitizer exports into a trace dataset (the
command lives in `pantojax.cli.digitize`)."""

import sys

from .cli.digitize import main

if __name__ == "__main__":
    sys.exit(main())
