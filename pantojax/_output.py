"""Output paths, checked before any work starts, and files written atomically.

Every command that writes checks each output path first (`check_output_file`,
`check_output_dir`): a file where a folder is wanted, a folder that cannot be written, an
existing file without `--overwrite`, an unsupported figure type. Files are then written under
a temporary name in the same folder and renamed into place (`atomic_write`, `atomic_target`),
so an interrupted or failed write never leaves a half file, and a folder a failed run created
is removed again if it stayed empty (`made_dirs`, `remove_empty`).
"""

import contextlib
import json
import os
import tempfile
from pathlib import Path

from ._errors import InputError

PLOT_SUFFIXES = (".png", ".pdf", ".svg")


def _writable(folder: Path, what: str) -> None:
    """Refuse a folder that cannot take a new file (tried, since root passes access())."""
    try:
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=".pantojax-check-")
    except OSError as e:
        raise InputError(f"cannot write in folder {folder}: {e.strerror}", where=what) from None
    os.close(fd)
    os.unlink(tmp)


NAME_MAX = 255  # bytes in one file or folder name, on the usual file systems


def _check_names(path, what: str) -> None:
    """Refuse a path with a name the file system cannot hold (checked before any work: the
    fit would otherwise fail when it writes its results)."""
    for part in Path(path).parts:
        if len(part.encode("utf-8", "surrogateescape")) > NAME_MAX:
            raise InputError(f"the name {part[:20]!r}... is {len(part)} characters; a file"
                             f" system takes at most {NAME_MAX} bytes per name", where=what)


def _existing_ancestor(p: Path) -> Path:
    a = p.absolute()
    while not a.exists() and a != a.parent:
        a = a.parent
    return a


def check_output_file(
    path, *, what: str, overwrite: bool = False, suffixes: tuple[str, ...] | None = None
) -> None:
    """Refuse an output file that could not be written, or would overwrite a user's file.

    Arguments:
        path: the file (None: nothing to check).
        what: the option or key that named it, for the message.
        overwrite: allow replacing an existing file.
        suffixes: allowed extensions (lower case, with the dot), or None for any.
    """
    if path is None:
        return
    if not str(path).strip():
        raise InputError("is empty; give a file name", where=what)
    _check_names(path, what)
    p = Path(path)
    if suffixes is not None and p.suffix.lower() not in suffixes:
        got = repr(p.suffix) if p.suffix else "no extension"
        raise InputError(
            f"{path}: unsupported file type ({got}); expected one of {', '.join(suffixes)}",
            where=what,
        )
    if p.is_dir():
        raise InputError(f"{path} is a folder; expected a file name", where=what)
    if p.exists() and not overwrite:
        raise InputError(f"{path} exists; choose another name or pass --overwrite", where=what)
    parent = p.absolute().parent
    if not parent.exists():
        raise InputError(f"folder {str(p.parent)!r} does not exist", where=what)
    if not parent.is_dir():
        raise InputError(f"{p.parent} is a file, not a folder", where=what)
    _writable(parent, what)


def check_output_dir(path, *, what: str, overwrite: bool = False, may_exist: bool = True) -> None:
    """Refuse an output folder that is a file, sits under a file, cannot be written, or (when
    not `overwrite`) already holds files; `may_exist=False` refuses an existing one too."""
    _check_names(path, what)
    p = Path(path)
    if p.exists():
        if not p.is_dir():
            raise InputError(f"{path} exists and is not a folder", where=what)
        if not may_exist:
            raise InputError(f"{path} exists; choose another folder", where=what)
        if any(p.iterdir()) and not overwrite:
            raise InputError(
                f"folder {path} exists and is not empty; choose another or pass --overwrite",
                where=what,
            )
        _writable(p, what)
        return
    a = _existing_ancestor(p)
    if not a.is_dir():
        raise InputError(f"{path}: {a} is a file, not a folder", where=what)
    _writable(a, what)


def made_dirs(path) -> list[Path]:
    """mkdir -p, returning the folders it created (deepest last), for `remove_empty`."""
    p = Path(path)
    missing = []
    a = p.absolute()
    while not a.exists():
        missing.append(a)
        a = a.parent
    p.mkdir(parents=True, exist_ok=True)
    return missing[::-1]


def remove_empty(dirs) -> None:
    """Remove those of `dirs` (as from `made_dirs`) that are empty, deepest first."""
    for d in reversed(list(dirs)):
        with contextlib.suppress(OSError):
            d.rmdir()


@contextlib.contextmanager
def atomic_target(path):
    """A temporary path beside `path` (same extension) to write to; renamed onto `path` when
    the block ends without an exception, removed otherwise."""
    p = Path(path)
    tmp = p.with_name(f".{p.stem}.tmp-{os.getpid()}{p.suffix}")
    try:
        yield tmp
        os.replace(tmp, p)
    finally:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()


def atomic_write(path, data: str | bytes) -> None:
    """Write `data` to `path` through a temporary file and a rename (flushed to disk first)."""
    with atomic_target(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(data.encode("utf-8") if isinstance(data, str) else data)
            f.flush()
            os.fsync(f.fileno())


def write_json(path, doc, *, indent: int = 1) -> None:
    """Write `doc` to `path` as one JSON document and a newline (NaN and inf refused, so the
    file is valid JSON for any reader), atomically."""
    atomic_write(path, json.dumps(doc, indent=indent, allow_nan=False) + "\n")
