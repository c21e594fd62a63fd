"""The one registry of `python -m pantojax` commands. Each command is a module of this
package exposing HELP, build(parser) and run(args): it parses, calls the library and formats
the result; nothing else."""

import importlib
import importlib.util

from ._parser import run_main

_NAMES = {
    "static": "static uplift F_c over control-bar height (Fig. 3.7)",
    "linear": "linearised 2-mass parameters over height (Table 2.1, Figs. 2.7-2.9)",
    "simulate": "one nonlinear simulation of the test rig, written as a dataset CSV",
    "study": "vmapped sensitivity studies (Chapter 2 reproductions, gradient sensitivities)",
}


def _module(name):
    return importlib.import_module(f"pantojax.cli.{name}")


def _entry(name):
    return (
        _NAMES[name],
        lambda p: _module(name).build(p),
        lambda args: _module(name).run(args),
    )


# Only commands whose module is present: every parser is built at start-up, so one absent
# module would otherwise turn every command into an import traceback.
COMMANDS = {
    name: _entry(name)
    for name in _NAMES
    if importlib.util.find_spec(f"pantojax.cli.{name}") is not None
}


def main(argv=None) -> int:
    """`python -m pantojax COMMAND ...`: the exit status (0, 1 on a failed solve or a
    file-system fault, 2 on bad input, 130 on Ctrl-C)."""
    return run_main(
        "python -m pantojax",
        "The BS129 pantograph model: static curve, linearised parameters, simulations, studies.",
        COMMANDS,
        argv,
    )
