"""YAML for configs and manifests: safe loading that refuses a key given twice.

PyYAML keeps the last of two equal keys without a word, so a second `rig:` block or a
repeated `K_h:` silently replaced the first. Here a duplicate in any mapping is an error
naming the key and the lines of both copies; and an exponent without a decimal point
(`1e4`) is a number, as in YAML 1.2, not PyYAML's string.
"""

import re
from typing import Any

import yaml

from ._errors import InputError


class _DuplicateKey(yaml.YAMLError):
    def __init__(self, key, first: int, second: int):
        super().__init__(f"duplicate key {key!r} (lines {first} and {second})")
        self.key, self.first, self.second = key, first, second


class _UniqueKeyLoader(yaml.SafeLoader):
    """SafeLoader whose mappings refuse a key that appears twice."""


def _mapping(loader: yaml.SafeLoader, node: yaml.MappingNode, deep: bool = False):
    seen: dict[Any, int] = {}
    for key_node, _ in node.value:
        if key_node.tag == "tag:yaml.org,2002:merge":
            continue
        key = loader.construct_object(key_node, deep=True)
        line = key_node.start_mark.line + 1
        try:
            first = seen.get(key)
        except TypeError:  # an unhashable key: let the safe constructor report it
            continue
        if first is not None:
            raise _DuplicateKey(key, first, line)
        seen[key] = line
    return yaml.SafeLoader.construct_mapping(loader, node, deep=deep)


_UniqueKeyLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _mapping)
# YAML 1.1 (PyYAML's) reads 1e4, 1e-6 and 1.5e3 (an exponent with no point or no sign) as
# strings; YAML 1.2, and every user, reads them as numbers
_EXPONENT = r"^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9]+)[eE][-+]?[0-9]+$"
_UniqueKeyLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float", re.compile(_EXPONENT), list("-+.0123456789")
)


def parse_yaml(text: str, where: str) -> Any:
    """Parse YAML text; syntax errors and duplicate keys raise one `InputError` at `where`
    naming the line(s)."""
    try:
        loader = _UniqueKeyLoader(text)  # a SafeLoader that refuses duplicate keys
        try:
            return loader.get_single_data()
        finally:
            loader.dispose()
    except _DuplicateKey as e:
        raise InputError(
            f"duplicate key {e.key!r} at lines {e.first} and {e.second}; a key may appear"
            " only once in a mapping (remove or merge one copy)",
            where=where,
        ) from None
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        if mark is not None:
            where = f"{where}: line {mark.line + 1}, column {mark.column + 1}"
        problem = getattr(e, "problem", None) or str(e).splitlines()[0]
        raise InputError(f"YAML syntax error (not valid YAML): {problem}", where=where) from None


def read_text_utf8(path, where: str, what: str) -> str:
    """A text file's contents (UTF-8, an optional BOM); one-line errors for unreadable or
    non-UTF-8 files."""
    try:
        with open(path, encoding="utf-8-sig") as f:
            return f.read()
    except UnicodeDecodeError as e:
        raise InputError(
            f"{what} is not UTF-8 text (byte 0x{e.object[e.start]:02x} at offset {e.start});"
            " save it as UTF-8",
            where=where,
        ) from None
    except OSError as e:
        raise InputError(f"cannot read {what}: {e.strerror}", where=where) from None
