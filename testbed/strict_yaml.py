"""Strict YAML files: safe loading, then pydantic validation with one clear error.

Scenario and battery files share this: an unknown key, a wrong type or an impossible
value becomes one :class:`~testbed.errors.InputError` naming the file and the dotted
field (``traffic.flows[0].entry``), never a traceback.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, TypeVar

import yaml
from pydantic import TypeAdapter, ValidationError

from testbed.errors import InputError

T = TypeVar("T")
_UNKNOWN = ("unexpected_keyword_argument", "extra_forbidden")


def read_yaml(path: str | Path, kind: str) -> Any:
    """The parsed content of a YAML file (safe loader). ``kind`` names it in errors."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "", f"{kind} file not found")
    try:
        with path.open(encoding="utf-8") as fh:
            return yaml.safe_load(fh)
    except yaml.YAMLError as exc:
        raise InputError(path, "", f"not valid YAML: {exc}") from None
    except UnicodeDecodeError:
        raise InputError(path, "", "not a UTF-8 text file") from None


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
            msg = f"{msg} (got {err['input']!r})"
        raise InputError(source, loc, msg) from None
