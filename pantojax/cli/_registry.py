"""Registry of `python -m pantojax` commands; each lives in its own `_cmd_<name>.py` module
exposing HELP, build(parser) and run(args)."""

import importlib
import importlib.util

_NAMES = {
    "static": "static uplift F_c over control-bar height (Fig. 3.7)",
    "linear": "linearised 2-mass parameters over height (Table 2.1, Figs. 2.7-2.9)",
    "simulate": "one nonlinear simulation of the test rig, written as a dataset CSV",
    "study": "vmapped sensitivity studies (Chapter 2 reproductions, gradient sensitivities)",
}


def _module(name):
    return importlib.import_module(f"pantojax._cmd_{name}")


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
    if importlib.util.find_spec(f"pantojax._cmd_{name}") is not None
}
