"""Strict reading of our TOML configs: every value has a source, every key is known, every error names file and key.

Convention of the files under ``configs/`` (see configs/README.md):

* a physical value is ``key = { value = X, source = "study §…" }`` or ``key = { value = X, assumed = "why" }``;
* a table whose values share one origin says so once: ``source = "…"`` or ``assumed = "…"`` inside the table,
  and its other keys may then be plain values (``speed_rpm = [800, 900, …]``);
* ``note`` is free text anywhere; names and references (``engine = "cat_c7"``) need no source.

A :class:`Node` wraps one table; its accessors validate, record where each value comes from, and remember which
keys were read, so that :meth:`Node.finish` can refuse a misspelt or unknown key.
"""

from __future__ import annotations

import math
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path

from fmtvproc.errors import ConfigError

_ORIGIN_KEYS = ("source", "assumed")
_RESERVED = (*_ORIGIN_KEYS, "note")


@dataclass(frozen=True)
class Origin:
    """Where a config value comes from: ``kind`` is "source" (the study or another reference) or "assumed"."""

    kind: str
    text: str

    def __str__(self) -> str:
        return f"{self.kind}: {self.text}"


def read_toml(path: Path) -> tuple[dict, str]:
    """Parse a TOML file; a syntax error becomes a ConfigError with the file and line."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError as exc:
        raise ConfigError("config file not found", path=path, hint="check the name or the path") from exc
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"cannot read config file ({exc})", path=path, hint="give a UTF-8 TOML file") from exc
    try:
        return tomllib.loads(text), text
    except tomllib.TOMLDecodeError as exc:
        match = re.search(r"at line (\d+)", str(exc))
        raise ConfigError(f"TOML syntax error: {exc}", path=path, line=int(match.group(1)) if match else None,
                          hint="fix the TOML syntax") from exc


def _line_of(text: str, dotted: str) -> int | None:
    """Best-effort 1-based line of a dotted key in TOML text: the key's line inside its table header."""
    parts = [p for p in dotted.split(".") if not p.startswith("[")]
    if not parts:
        return None
    lines = text.splitlines()
    leaf = re.escape(parts[-1].strip('"'))
    key_re = re.compile(rf'^\s*"?{leaf}"?\s*=')
    # the table that holds the leaf, e.g. [engine.wot]; search below its header first
    table = ".".join(parts[:-1])
    start = 0
    if table:
        header_re = re.compile(rf"^\s*\[\[?\s*{re.escape(table)}\s*\]\]?\s*$")
        for i, line in enumerate(lines):
            if header_re.match(line):
                start = i + 1
                break
    for i in range(start, len(lines)):
        if i > start and lines[i].lstrip().startswith("[") and table:
            break
        if key_re.match(lines[i]):
            return i + 1
    for i, line in enumerate(lines):
        if key_re.match(line):
            return i + 1
    return None


class Node:
    """One TOML table of a config file, read strictly."""

    def __init__(self, data: dict, path: Path, text: str, prefix: str = "", origin: Origin | None = None,
                 provenance: dict | None = None):
        if not isinstance(data, dict):
            raise ConfigError("must be a table", path=path, key=prefix or "(top level)", line=_line_of(text, prefix))
        self.data = data
        self.path = path
        self.text = text
        self.prefix = prefix
        self.provenance = {} if provenance is None else provenance
        self._used: set[str] = set()
        self._children: list[Node] = []
        self.origin = origin
        own = [k for k in _ORIGIN_KEYS if k in data]
        if len(own) > 1:
            self.error("source", "give either 'source' or 'assumed', not both")
        if own:
            self._used.add(own[0])
            text_value = data[own[0]]
            if not isinstance(text_value, str) or not text_value.strip():
                self.error(own[0], "must be a non-empty text saying where the values come from")
            self.origin = Origin(own[0], text_value)
        if "note" in data:
            self._used.add("note")

    @classmethod
    def from_file(cls, path: Path) -> Node:
        data, text = read_toml(path)
        return cls(data, path, text)

    # -- errors -------------------------------------------------------------------------------------------------
    def key_path(self, key: str) -> str:
        if not key:
            return self.prefix or "(top level)"
        return f"{self.prefix}.{key}" if self.prefix else key

    def error(self, key: str, what: str, hint: str | None = None):
        dotted = self.key_path(key)
        raise ConfigError(what, path=self.path, key=dotted, line=_line_of(self.text, dotted), hint=hint)

    # -- structure ----------------------------------------------------------------------------------------------
    def has(self, key: str) -> bool:
        return key in self.data

    def child(self, key: str, *, optional: bool = False) -> Node | None:
        if key not in self.data:
            if optional:
                return None
            self.error(key, "missing table", hint=f"add a [{self.key_path(key)}] table")
        self._used.add(key)
        node = Node(self.data[key], self.path, self.text, self.key_path(key), self.origin, self.provenance)
        self._children.append(node)
        return node

    def children(self, key: str) -> list[Node]:
        """An array of tables (``[[key]]``)."""
        if key not in self.data:
            self.error(key, "missing array of tables", hint=f"add one or more [[{self.key_path(key)}]] tables")
        items = self.data[key]
        if not isinstance(items, list) or not items:
            self.error(key, "must be a non-empty array of tables")
        self._used.add(key)
        nodes = []
        for i, item in enumerate(items):
            node = Node(item, self.path, self.text, f"{self.key_path(key)}[{i}]", self.origin, self.provenance)
            self._children.append(node)
            nodes.append(node)
        return nodes

    def data_keys(self) -> list[str]:
        """Keys of this table that are not source/assumed/note, in file order."""
        return [k for k in self.data if k not in _RESERVED]

    def finish(self) -> None:
        """Refuse keys that no accessor read (a typo, or a value that would be silently ignored)."""
        for key in self.data:
            if key not in self._used:
                known = sorted(self._used - set(_RESERVED))
                self.error(key, "unknown key", hint=f"check the spelling; known keys here: {', '.join(known)}")
        for node in self._children:
            node.finish()

    # -- leaves -------------------------------------------------------------------------------------------------
    def _raw(self, key: str, optional: bool):
        if key not in self.data:
            if optional:
                return None, None
            self.error(key, "missing key", hint=f"add '{key} = {{ value = …, source = \"…\" }}'")
        self._used.add(key)
        raw = self.data[key]
        origin = self.origin
        if isinstance(raw, dict):
            extra = set(raw) - {"value", *_RESERVED}
            if "value" not in raw or extra:
                self.error(key, "a sourced value is { value = …, source = \"…\" } or { value = …, assumed = \"…\" }")
            given = [k for k in _ORIGIN_KEYS if k in raw]
            if len(given) != 1 or not isinstance(raw[given[0]], str) or not raw[given[0]].strip():
                self.error(key, "needs exactly one of source = \"…\" or assumed = \"…\" with a non-empty text")
            origin = Origin(given[0], raw[given[0]])
            raw = raw["value"]
        if origin is None:
            self.error(key, "has no source", hint="write { value = …, source = \"study §…\" } or assumed = \"why\"")
        self.provenance[self.key_path(key)] = origin
        return raw, origin

    def number(self, key: str, *, min: float | None = None, max: float | None = None, positive: bool = False,
               integer: bool = False, optional: bool = False, default: float | None = None) -> float | None:
        raw, _ = self._raw(key, optional)
        if raw is None:
            return default
        return self._check_number(key, raw, min=min, max=max, positive=positive, integer=integer)

    def _check_number(self, key, raw, *, min, max, positive, integer, index=None):
        where = key if index is None else f"{key}[{index}]"
        if isinstance(raw, bool) or not isinstance(raw, int | float):
            self.error(where, f"must be a number, got {raw!r}")
        if integer and (isinstance(raw, float) and not raw.is_integer()):
            self.error(where, f"must be a whole number, got {raw!r}")
        value = int(raw) if integer else float(raw)
        if not math.isfinite(value):
            self.error(where, f"must be finite, got {raw!r}")
        if positive and value <= 0:
            self.error(where, f"must be positive, got {raw!r}")
        if min is not None and value < min:
            self.error(where, f"must be at least {min}, got {raw!r}")
        if max is not None and value > max:
            self.error(where, f"must be at most {max}, got {raw!r}")
        return value

    def numbers(self, key: str, *, length: int | None = None, min_length: int = 1, increasing: bool = False,
                min: float | None = None, max: float | None = None, positive: bool = False,
                integer: bool = False) -> tuple:
        raw, _ = self._raw(key, False)
        if not isinstance(raw, list):
            self.error(key, f"must be an array of numbers, got {raw!r}")
        if length is not None and len(raw) != length:
            self.error(key, f"must have {length} entries, has {len(raw)}")
        if len(raw) < min_length:
            self.error(key, f"must have at least {min_length} entries, has {len(raw)}")
        values = tuple(self._check_number(key, v, min=min, max=max, positive=positive, integer=integer, index=i)
                       for i, v in enumerate(raw))
        if increasing:
            for i in range(1, len(values)):
                if values[i] <= values[i - 1]:
                    self.error(f"{key}[{i}]", f"must increase strictly, {values[i]} follows {values[i - 1]}")
        return values

    def flag(self, key: str) -> bool:
        raw, _ = self._raw(key, False)
        if not isinstance(raw, bool):
            self.error(key, f"must be true or false, got {raw!r}")
        return raw

    def string(self, key: str, *, choices: tuple[str, ...] | None = None, optional: bool = False,
               sourced: bool = False, default: str | None = None) -> str | None:
        """A text value; a name or reference needs no source unless ``sourced``."""
        if sourced:
            raw, _ = self._raw(key, optional)
        else:
            if key not in self.data:
                if optional:
                    return default
                self.error(key, "missing key")
            self._used.add(key)
            raw = self.data[key]
        if raw is None:
            return default
        if not isinstance(raw, str) or not raw.strip():
            self.error(key, f"must be a non-empty text, got {raw!r}")
        if choices is not None and raw not in choices:
            self.error(key, f"must be one of {', '.join(choices)}, got {raw!r}")
        return raw

    def strings(self, key: str, *, length: int | None = None, sourced: bool = True) -> tuple[str, ...]:
        """An array of texts; names and references (``sourced=False``) need no source, like ``string``."""
        if sourced:
            raw, _ = self._raw(key, False)
        else:
            if key not in self.data:
                self.error(key, "missing key")
            self._used.add(key)
            raw = self.data[key]
        if not isinstance(raw, list) or not all(isinstance(v, str) and v for v in raw):
            self.error(key, f"must be an array of texts, got {raw!r}")
        if length is not None and len(raw) != length:
            self.error(key, f"must have {length} entries, has {len(raw)}")
        return tuple(raw)
