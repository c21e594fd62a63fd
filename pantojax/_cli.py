"""Old home of the command-line plumbing, kept only while fit/ still imports it from here:
the public names are in `pantojax.cli` (`Parser`, `guarded`, ...)."""

from .cli._parser import Parser as _Parser  # noqa: F401
from .cli._parser import guarded as guarded  # noqa: F401
