"""The TOML text and values of a sweep spec: the line a key is on, the type checks TOML's
unbounded integers need, and how a value is shown in a one-line message (a TOML value may
be a 4000-digit integer).
"""

from __future__ import annotations

import re

#: TOML integers are unbounded; RunParams, the store and the engine hold them as int64
INT64_MAX = 2**63 - 1
#: a [table] header line of TOML
_TABLE_RE = re.compile(r"^\s*\[\s*([A-Za-z0-9_.\-\" ]+?)\s*\]\s*(#.*)?$")


def line_of(text: str, table: str | None, key: str | None = None) -> int | None:
    """1-based line of `key = ...` inside [table] (or of the [table] header when key is None)."""
    current = None
    key_re = re.compile(rf"^\s*\"?{re.escape(key)}\"?\s*=") if key else None
    for number, line in enumerate(text.splitlines(), start=1):
        match = _TABLE_RE.match(line)
        if match:
            current = match.group(1).replace('"', "").strip()
            if key is None and current == table:
                return number
            continue
        if key_re is not None and current == table and key_re.match(line):
            return number
    return None


def is_number(value) -> bool:
    """An int or float that converts to a float (TOML integers are unbounded: 10**400 does not)."""
    if not isinstance(value, (int, float)) or isinstance(value, bool):
        return False
    try:
        float(value)
    except OverflowError:
        return False
    return True


def is_int(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def int_text(value: int) -> str:
    """A TOML integer for a message: as it is, or its size when it is too long to print."""
    if value.bit_length() <= 128:
        return str(value)
    return f"an integer of about {int(value.bit_length() * 0.30103)} digits"


def value_text(value) -> str:
    """repr of a value for a message, cut when long (a TOML value may be a 4000-digit integer)."""
    text = repr(value)
    return text if len(text) <= 80 else f"{text[:60]}... ({len(text)} characters)"


def values_text(values) -> str:
    """value_text of a value for a message; a long list cut to its first few values."""
    if not isinstance(values, list) or len(values) <= 8:
        return value_text(values)
    return f"[{', '.join(map(value_text, values[:8]))}, ... ({len(values)} values)]"


__all__ = ["INT64_MAX", "int_text", "is_int", "is_number", "line_of", "value_text", "values_text"]
