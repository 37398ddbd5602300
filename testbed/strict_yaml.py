"""Strict YAML files: bounded safe loading, then pydantic validation with one clear error.

Scenario and battery files share this: an unknown key, a wrong type or an impossible
value becomes one :class:`~testbed.errors.InputError` naming the file and the dotted
field (``traffic.flows[0].entry``), never a traceback.

Before anything is built from a file it is bounded: at most :data:`MAX_FILE_BYTES`
bytes, and its node graph is measured as composed, before any alias is expanded: at most
:data:`MAX_DEPTH` levels of nesting and :data:`MAX_NODES` nodes once every alias is
expanded (an "alias bomb" of nested anchors is refused, not expanded), no recursive
alias.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any, TypeVar

import yaml
from pydantic import TypeAdapter, ValidationError

from testbed.errors import InputError

T = TypeVar("T")
_UNKNOWN = ("unexpected_keyword_argument", "extra_forbidden")

#: The largest scenario or battery file read (the library's are a few kB).
MAX_FILE_BYTES = 1 << 20
#: The deepest nesting of mappings and lists (the library's files nest 4 levels).
MAX_DEPTH = 32
#: The most nodes a file may hold with every alias expanded.
MAX_NODES = 100_000
#: A YAML 1.1 float written without a dot (``1e9``), which YAML reads as a string.
_DOTLESS_FLOAT = re.compile(r"^[-+]?[0-9]+[eE][-+]?[0-9]+$")


def _expanded_nodes(node: yaml.Node, depth: int, seen: dict[int, int],
                    open_: set[int], where: str) -> int:
    """Nodes under ``node`` with every alias expanded (shared nodes counted each time they
    are used); raises InputError past the limits or on a recursive alias."""
    key = id(node)
    if key in seen:
        return seen[key]
    if key in open_:
        raise ValueError(f"{where}: a recursive alias (an anchor used inside itself)")
    if depth > MAX_DEPTH:
        raise ValueError(f"{where}: nested deeper than {MAX_DEPTH} levels")
    open_.add(key)
    total = 1
    if isinstance(node, yaml.SequenceNode):
        for i, child in enumerate(node.value):
            total += _expanded_nodes(child, depth + 1, seen, open_, f"{where}[{i}]")
            if total > MAX_NODES:
                break
    elif isinstance(node, yaml.MappingNode):
        for k, v in node.value:
            name = k.value if isinstance(k, yaml.ScalarNode) else "?"
            total += _expanded_nodes(k, depth + 1, seen, open_, where)
            total += _expanded_nodes(v, depth + 1, seen, open_,
                                     f"{where}.{name}" if where else str(name))
            if total > MAX_NODES:
                break
    open_.discard(key)
    if total > MAX_NODES:
        raise ValueError(f"{where or 'the file'}: more than {MAX_NODES} values once its "
                         "aliases are expanded (an alias bomb?)")
    seen[key] = total
    return total


def load_bounded(text: str) -> Any:
    """``yaml.safe_load`` of ``text`` after checking its composed node graph against
    :data:`MAX_DEPTH` and :data:`MAX_NODES` (raises ValueError naming where)."""
    loader = yaml.SafeLoader(text)
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        _expanded_nodes(node, 0, {}, set(), "")
        return loader.construct_document(node)
    finally:
        loader.dispose()


def read_yaml(path: str | Path, kind: str) -> Any:
    """The parsed content of a YAML file (bounded safe loader, see the module doc).
    ``kind`` names it in errors."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "", f"{kind} file not found")
    size = path.stat().st_size
    if size > MAX_FILE_BYTES:
        raise InputError(path, "", f"{size} bytes: a {kind} file is at most "
                                   f"{MAX_FILE_BYTES} bytes")
    try:
        return load_bounded(path.read_text(encoding="utf-8"))
    except yaml.YAMLError as exc:
        raise InputError(path, "", f"not valid YAML: {exc}") from None
    except UnicodeDecodeError:
        raise InputError(path, "", "not a UTF-8 text file") from None
    except RecursionError:
        raise InputError(path, "", f"nested deeper than {MAX_DEPTH} levels") from None
    except ValueError as exc:
        where, _, what = str(exc).partition(": ")
        raise InputError(path, where, what) from None


def format_loc(loc: tuple[int | str, ...]) -> str:
    """pydantic's error location as a dotted path with [index] parts."""
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        elif part.isidentifier():  # pydantic also names union branches ("int", "tuple[..]")
            out += f".{part}" if out else str(part)
    return out


def first_unsupported(value: Any, where: str) -> tuple[str, Any]:
    """Path and value of the first thing in parsed YAML that JSON cannot hold."""
    if isinstance(value, dict):
        for k, v in value.items():
            if not isinstance(k, str):
                return f"{where}.{k}" if where else str(k), k
            found = first_unsupported(v, f"{where}.{k}" if where else k)
            if found[0] != "" or found[1] is not None:
                return found
        return "", None
    if isinstance(value, list):
        for i, v in enumerate(value):
            found = first_unsupported(v, f"{where}[{i}]")
            if found[0] != "" or found[1] is not None:
                return found
        return "", None
    if value is None or isinstance(value, str | int | float | bool):
        return "", None
    return where, value


def validate(adapter: TypeAdapter[T], raw: Any, source: str | Path, kind: str) -> T:
    """Validate a parsed mapping strictly; ``source`` is recorded in its ``source`` field.

    Raises:
        InputError: naming ``source`` and the dotted field of the first problem (an
            unknown key first: it usually explains a "missing" one next to it).
    """
    if not isinstance(raw, dict):
        raise InputError(source, "", f"a {kind} file must be a YAML mapping at the top level")
    if "source" in raw:
        raise InputError(source, "source", "unknown key")
    try:
        text = json.dumps({**raw, "source": str(source)})
    except (TypeError, ValueError):  # odd YAML values (dates, sets, non-string keys)
        where, value = first_unsupported(raw, "")
        raise InputError(source, where, f"unsupported value {value!r} "
                                        f"({type(value).__name__}); quote it") from None
    try:
        return adapter.validate_json(text, strict=True)
    except ValidationError as exc:
        errors = exc.errors()
        errors.sort(key=lambda e: e["type"] not in _UNKNOWN)
        err = errors[0]
        loc = format_loc(tuple(err["loc"]))
        msg = err["msg"]
        if err["type"] in _UNKNOWN:
            msg = "unknown key"
        elif err["type"] in ("missing", "missing_argument"):
            msg = "required key is missing"
        elif msg.startswith("Value error, "):
            msg = msg.removeprefix("Value error, ")
            # Checks in __post_init__ say "field: what is wrong": name the leaf field.
            head, sep, rest = msg.partition(": ")
            if sep and head.isidentifier():
                loc = f"{loc}.{head}" if loc else head
                msg = rest
        elif "input" in err:
            got = err["input"]
            msg = f"{msg} (got {got!r})"
            if isinstance(got, str) and _DOTLESS_FLOAT.match(got):
                mant, _, exp = got.lower().partition("e")
                msg += (f"; YAML reads a float without a dot as text: write "
                        f"{mant}.0e{exp if exp.startswith(('-', '+')) else '+' + exp}")
        raise InputError(source, loc, msg) from None
