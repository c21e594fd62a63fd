"""The one error type for bad user input (configs, datasets, command-line values).

Commands catch it at the top, print its message and exit with status 2, so a user sees one
clear sentence naming the file, the field or line, the value and what was expected, and
never a traceback.
"""


class InputError(ValueError):
    """Bad user input. The message names where (file, key or line), the value, and what was
    expected."""

    def __init__(self, message: str, *, where: str | None = None):
        self.where = where
        super().__init__(f"{where}: {message}" if where else message)
