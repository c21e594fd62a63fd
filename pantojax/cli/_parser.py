"""Shared command-line plumbing: one error line and exit 2 for bad input, JSON output."""

import argparse
import json
import os
import sys
from collections.abc import Callable, Sequence

from .._errors import InputError
from .._output import PLOT_SUFFIXES, check_output_file


def add_common(p: argparse.ArgumentParser, *, config: bool = True) -> None:
    """--config, --json and --plot, which every model command takes."""
    if config:
        p.add_argument(
            "--config",
            default="bs129.yaml",
            help="config file; a bare name is looked up in ./ then configs/ (default: %(default)s)",
        )
    p.add_argument("--json", action="store_true", help="print one JSON document, nothing else")
    p.add_argument("--plot", metavar="FILE", help="write a figure (PNG, PDF or SVG)")


def emit_json(doc) -> None:
    """Print `doc` as one indented JSON document on stdout (NaN and inf refused)."""
    json.dump(doc, sys.stdout, indent=2, allow_nan=False)
    sys.stdout.write("\n")


def check_new_file(path: str | None, *, overwrite: bool = False, what: str = "--plot") -> None:
    """Refuse an output file that cannot be written or would overwrite a user's file unless
    asked; a `--plot` must name a PNG, PDF or SVG file."""
    suffixes = PLOT_SUFFIXES if what == "--plot" else None
    check_output_file(path, what=what, overwrite=overwrite, suffixes=suffixes)


class Parser(argparse.ArgumentParser):
    """An `argparse.ArgumentParser` whose usage errors are bad input like any other: an
    `InputError` naming the program (one `error:` line and status 2 under `guarded`), never
    argparse's own exit. Every command line of the project (pantojax and fit) uses it."""

    def error(self, message):
        raise InputError(f"{message} (see --help)", where=f"{self.prog}")


def guarded(fn: Callable[[], int | None]) -> int:
    """Run a command body: InputError -> one `error: ...` line on stderr and status 2; Ctrl-C ->
    status 130; a file-system fault (OSError) -> one `error:` line and status 1; any other
    exception (a defect, or a numerical failure no check caught) -> one `error: internal
    error ...` line and status 1, its traceback only with PANTOJAX_TRACEBACK=1."""
    try:
        return int(fn() or 0)
    except InputError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except OSError as e:  # a fault of the file system (disk full, a folder gone), not a bug
        name = f"{e.filename}: " if e.filename else ""
        print(f"error: {name}{e.strerror or e}", file=sys.stderr)
        return 1
    except Exception as e:
        if os.environ.get("PANTOJAX_TRACEBACK"):
            raise
        where = _innermost_project_frame(e)
        text = (str(e).strip().splitlines() or [""])[0][:300]
        print(
            f"error: internal error: {type(e).__name__}: {text}{where} (a defect, not your input:"
            " please report it; PANTOJAX_TRACEBACK=1 shows the traceback)",
            file=sys.stderr,
        )
        return 1


def _innermost_project_frame(e: BaseException) -> str:
    """' at module.py:line' of the innermost frame in pantojax or fit, or ''."""
    import traceback

    here = ""
    for fr in traceback.extract_tb(e.__traceback__):
        parts = fr.filename.replace("\\", "/").split("/")
        if "site-packages" in parts or "dist-packages" in parts:
            continue
        for pkg in ("pantojax", "fit"):
            if pkg in parts[:-1]:
                i = len(parts) - 1 - parts[::-1].index(pkg)
                here = f" at {'/'.join(parts[i:])}:{fr.lineno}"
    return here


def run_main(
    prog: str,
    description: str,
    commands: dict[str, tuple[str, Callable[[argparse.ArgumentParser], None], Callable]],
    argv: Sequence[str] | None = None,
) -> int:
    """Dispatch `prog COMMAND ...`; InputError -> `error: ...` on stderr and status 2."""
    parser = Parser(prog=prog, description=description)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)
    for name, (help_, build, _) in commands.items():
        build(sub.add_parser(name, help=help_, description=help_))

    def body():
        args = parser.parse_args(argv)
        if args.command is None:
            parser.print_help()
            return 2
        return commands[args.command][2](args)

    return guarded(body)
