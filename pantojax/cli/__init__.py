"""The command-line layer shared by `python -m pantojax`, `python -m pantojax.digitize` and
`python -m fit`: one parser class, the common options, JSON output and the single guarded
exit (bad input -> one `error:` line and status 2, Ctrl-C -> 130, a file-system fault -> 1).
"""

from .._runtime import command_runtime as command_runtime
from ._parser import Parser as Parser
from ._parser import add_common as add_common
from ._parser import check_new_file as check_new_file
from ._parser import emit_json as emit_json
from ._parser import guarded as guarded
from ._parser import run_main as run_main
from ._registry import COMMANDS as COMMANDS
from ._registry import main as main
from ._study_parser import cluster_option as cluster_option

# The public API (what the API reference documents): every name imported above.
__all__ = [
    "Parser",
    "add_common",
    "cluster_option",
    "check_new_file",
    "emit_json",
    "guarded",
    "run_main",
    "COMMANDS",
    "command_runtime",
    "main",
]
