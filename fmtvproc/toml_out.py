"""A small deterministic TOML writer (tables, arrays, scalars, dates): the emulator's manifest and truth files, and
the configs the gap stage writes (a config's sourced value, ``{ value = ..., source = "..." }``, as an inline
table)."""

from __future__ import annotations

import datetime as dt
import math


def _value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(round(v, 9))
    if isinstance(v, dt.date | dt.datetime):
        return v.isoformat()
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if v is None:
        return '"none"'
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def _inline(d: dict) -> str:
    return "{ " + ", ".join(f"{_quoted(k)} = {_value(v)}" for k, v in d.items()) + " }"


def _is_inline(v, inline_key: str | None) -> bool:
    return isinstance(v, dict) and inline_key is not None and inline_key in v \
        and not any(isinstance(x, dict) for x in v.values())


def _quoted(key: str) -> str:
    return key if key.replace("_", "").replace("-", "").isalnum() else f'"{key}"'


def dumps(data: dict, comment: str = "", inline_key: str | None = None) -> str:
    """TOML text of a nested dict; lists of dicts become arrays of tables, and with ``inline_key`` a dict holding
    that key (and no table) an inline table."""
    lines = [f"# {line}" for line in comment.splitlines()]

    def table(prefix: str, d: dict):
        scalars = {k: v for k, v in d.items()
                   if _is_inline(v, inline_key) or not isinstance(v, dict) and not _is_table_list(v)}
        if prefix and scalars:
            lines.append(f"\n[{prefix}]")
        for k, v in scalars.items():
            lines.append(f"{_quoted(k)} = {_inline(v) if isinstance(v, dict) else _value(v)}")
        for k, v in d.items():
            if k in scalars:
                continue
            if isinstance(v, dict):
                table(f"{prefix}.{_quoted(k)}" if prefix else _quoted(k), v)
            elif _is_table_list(v):
                for item in v:
                    lines.append(f"\n[[{prefix + '.' if prefix else ''}{_quoted(k)}]]")
                    for ik, iv in item.items():
                        lines.append(f"{_quoted(ik)} = {_value(iv)}")

    table("", data)
    return "\n".join(lines) + "\n"


def _is_table_list(v) -> bool:
    return isinstance(v, list) and bool(v) and all(isinstance(x, dict) for x in v)
