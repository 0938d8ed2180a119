"""TOML text of a scenario's tables, as a person writes it: a matrix is a list of rows, one
row per line; a vector, one line.

`dumps` writes what `tomllib.loads` reads back to the same tables, exactly (floats by
`repr`, which round-trips); anything this writer cannot lay out that way (a value type it
does not know) goes to ``tomli_w``, so the text is always valid TOML.
"""

from __future__ import annotations

import json
import math
import re
import tomllib

import tomli_w

_BARE_KEY = re.compile(r"^[A-Za-z0-9_-]+$")
#: One row of a matrix, or a whole vector, on one line up to this many characters.
_LINE = 96


class _NotPlain(Exception):
    """A value outside what this writer lays out (given to tomli_w instead)."""


def dumps(data: dict) -> str:
    """TOML text of `data` (nested dicts, lists of dicts, numbers, strings, booleans and
    lists of them) that reads back to `data`."""
    try:
        lines: list[str] = []
        _table(lines, [], data)
        text = "\n".join(lines).lstrip("\n") + "\n"
        if tomllib.loads(text) == tomllib.loads(tomli_w.dumps(data)):
            return text
    except _NotPlain:
        pass
    return tomli_w.dumps(data)


def _is_table(value) -> bool:
    return isinstance(value, dict)


def _is_table_array(value) -> bool:
    return isinstance(value, list) and bool(value) and all(isinstance(v, dict) for v in value)


def _table(lines: list[str], path: list[str], table: dict) -> None:
    for key, value in table.items():
        if not (_is_table(value) or _is_table_array(value)):
            lines.append(f"{_key(key)} = {_value(value, indent='')}")
    for key, value in table.items():
        if _is_table(value):
            lines.append("")
            lines.append(f"[{_dotted(path + [key])}]")
            _table(lines, path + [key], value)
        elif _is_table_array(value):
            for item in value:
                lines.append("")
                lines.append(f"[[{_dotted(path + [key])}]]")
                _table(lines, path + [key], item)


def _dotted(path: list[str]) -> str:
    return ".".join(_key(k) for k in path)


def _key(key) -> str:
    key = str(key)
    return key if _BARE_KEY.match(key) else json.dumps(key)


def _value(value, indent: str) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False)
    if isinstance(value, dict):  # an inline table inside a list
        return "{ " + ", ".join(f"{_key(k)} = {_value(v, indent)}"
                                for k, v in value.items()) + " }"
    if isinstance(value, list):
        if not value:
            return "[]"
        if all(isinstance(v, list) for v in value):  # a matrix: one row per line
            inner = indent + "    "
            rows = [f"{inner}{_value(v, inner)}," for v in value]
            return "[\n" + "\n".join(rows) + f"\n{indent}]"
        flat = "[" + ", ".join(_value(v, indent) for v in value) + "]"
        if len(flat) <= _LINE or any(isinstance(v, list | dict) for v in value):
            return flat
        inner = indent + "    "
        return "[\n" + "\n".join(f"{inner}{_value(v, inner)}," for v in value) + f"\n{indent}]"
    raise _NotPlain(type(value).__name__)
