"""TOML text of the data a design holds (numbers, strings, booleans, lists, tables).

The toolkit writes design files back (tuned gains, the worst samples of a robustness study);
floats are written with ``repr`` so that the file reads back to the same bits. `toml_item`
gives the same text as a tomlkit item, to set into a user's file edited in place.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

from ..core.errors import DesignError

if TYPE_CHECKING:
    from tomlkit.items import Item

__all__ = ["toml_document", "toml_item", "toml_value"]

_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")


def _key(name: str) -> str:
    return name if _BARE_KEY.fullmatch(name) else toml_value(name)


def toml_value(value: Any) -> str:
    """A TOML value: tables become inline tables.

    Examples
    --------
    >>> toml_value({"v_r": "2", "limits": [-1.5, 1e-300]})
    '{ v_r = "2", limits = [-1.5, 1e-300] }'
    """
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            raise DesignError("toml", f"cannot write the non-finite number {value!r}")
        return repr(value)
    if isinstance(value, str):
        # JSON's escapes are TOML's, but a character beyond the BMP must stay itself (JSON
        # would write a surrogate pair, which TOML refuses) and DEL must be escaped
        return json.dumps(value, ensure_ascii=False).replace("\x7f", "\\u007f")
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    if isinstance(value, Mapping):
        return "{ " + ", ".join(f"{_key(k)} = {toml_value(v)}" for k, v in value.items()) + " }"
    raise DesignError("toml", f"cannot write a value of type {type(value).__name__}")


def toml_item(value: Any) -> Item:
    """A tomlkit item holding `toml_value`'s text of ``value`` (tables inline, floats by
    ``repr``), to set into a parsed document without changing the rest of its text.

    Examples
    --------
    >>> toml_item(0.1 + 0.2).as_string()
    '0.30000000000000004'
    >>> toml_item({"v": [-4, 4.0]}).as_string()
    '{ v = [-4, 4.0] }'
    """
    import tomlkit  # only where a tuned file is written: `simulate` starts without it

    return tomlkit.value(toml_value(value))


def _is_table_array(value: Any) -> bool:
    return isinstance(value, list) and bool(value) and all(isinstance(v, Mapping) for v in value)


def toml_document(document: Mapping[str, Any]) -> str:
    """A whole document: top-level values, then one ``[table]`` per table and ``[[array]]``
    entries for lists of tables; deeper tables are inline.

    Examples
    --------
    >>> print(toml_document({"name": "d", "parameters": {"k": 2.0}, "surfaces": [{"expr": "e"}]}))
    name = "d"
    <BLANKLINE>
    [parameters]
    k = 2.0
    <BLANKLINE>
    [[surfaces]]
    expr = "e"
    <BLANKLINE>
    """
    plain = {k: v for k, v in document.items() if not isinstance(v, Mapping)}
    plain = {k: v for k, v in plain.items() if not _is_table_array(v)}
    lines = [f"{_key(k)} = {toml_value(v)}" for k, v in plain.items()]
    for name, value in document.items():
        if isinstance(value, Mapping):
            lines += ["", f"[{_key(name)}]"]
            lines += [f"{_key(k)} = {toml_value(v)}" for k, v in value.items()]
        elif _is_table_array(value):
            for entry in value:
                lines += ["", f"[[{_key(name)}]]"]
                lines += [f"{_key(k)} = {toml_value(v)}" for k, v in entry.items()]
    return "\n".join(lines) + "\n"
