"""The one error type for bad user input (configs, datasets, command-line values).

Commands catch it at the top, print its message and exit with status 2, so a user sees one
clear sentence naming the file, the field or line, the value and what was expected, and
never a traceback.
"""

import difflib
from collections.abc import Iterable


class InputError(ValueError):
    """Bad user input. The message names where (file, key or line), the value, and what was
    expected."""

    def __init__(self, message: str, *, where: str | None = None):
        self.where = where
        super().__init__(f"{where}: {message}" if where else message)


def did_you_mean(name: str, allowed: Iterable[str]) -> str:
    """"; did you mean 'X'?" for the allowed name closest to a misspelt `name` (as spelt,
    then ignoring case), or "" when none is close."""
    allowed = list(allowed)
    lower = {a.lower(): a for a in allowed}
    close = difflib.get_close_matches(name, allowed, n=1, cutoff=0.6)
    if not close and name.lower() in lower:
        close = [lower[name.lower()]]
    if not close:
        close = [lower[c] for c in difflib.get_close_matches(name.lower(), list(lower), n=1)]
    return f"; did you mean {close[0]!r}?" if close else ""
