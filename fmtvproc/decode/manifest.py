"""The campaign manifest (DESIGN.md §2): the campaign's vehicle, DBC and track, and its tests."""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass
from pathlib import Path

from fmtvproc.config.toml_node import read_toml
from fmtvproc.errors import InputDataError

KINDS = ("drive_cycle", "coastdown")


@dataclass(frozen=True)
class TestEntry:
    id: str
    kind: str
    date: dt.date | None
    can_log: Path | None
    lapdaq: Path | None
    weather: Path | None
    cycle: str | None


@dataclass(frozen=True)
class Manifest:
    name: str
    vehicle: str
    dbc: str
    track: str
    vane_offset_deg: float
    tests: tuple[TestEntry, ...]
    path: Path

    @property
    def folder(self) -> Path:
        return self.path.parent


def load_manifest(path: str | Path) -> Manifest:
    """Read and check a manifest; file names are resolved against its folder and must exist."""
    path = Path(path)
    if path.is_dir():
        path = path / "manifest.toml"
    try:
        data, _ = read_toml(path)
    except Exception as exc:  # ConfigError from read_toml: a manifest is input data, same message
        raise InputDataError(getattr(exc, "what", str(exc)), path=path, line=getattr(exc, "line", None),
                             hint="give the campaign's manifest.toml") from exc
    if not isinstance(data, dict):  # pragma: no cover - tomllib always returns a dict
        raise InputDataError("not a TOML table", path=path)

    def need(table: dict, key: str, where: str, kind=str):
        if key not in table:
            raise InputDataError(f"key '{where}{key}' missing", path=path, hint=f"add {key} = ... to the manifest")
        value = table[key]
        if not isinstance(value, kind):
            raise InputDataError(f"key '{where}{key}' must be a {kind.__name__}, got {value!r}", path=path)
        return value

    campaign = data.get("campaign")
    if not isinstance(campaign, dict):
        raise InputDataError("no [campaign] table", path=path, hint="see DESIGN.md §2 for the manifest layout")
    installation = data.get("installation", {})
    vane = float(installation.get("vane_offset_deg", 180.0)) if isinstance(installation, dict) else 180.0
    tests = []
    raw_tests = data.get("test")
    if not isinstance(raw_tests, list) or not raw_tests:
        raise InputDataError("no [[test]] entries", path=path, hint="list the campaign's tests as [[test]] tables")
    seen = set()
    for i, t in enumerate(raw_tests):
        where = f"test[{i}]."
        test_id = need(t, "id", where)
        if test_id in seen:
            raise InputDataError(f"test id '{test_id}' appears twice", path=path, hint="give each test its own id")
        seen.add(test_id)
        kind = need(t, "kind", where)
        if kind not in KINDS:
            raise InputDataError(f"key '{where}kind' is '{kind}', expected one of {', '.join(KINDS)}", path=path)
        files = {}
        for key in ("can_log", "lapdaq", "weather"):
            if key in t:
                f = path.parent / need(t, key, where)
                if not f.is_file():
                    raise InputDataError(f"{key} file '{t[key]}' of test {test_id} not found", path=path,
                                         hint="check the file name in the manifest")
                files[key] = f
            else:
                files[key] = None
        if files["can_log"] is None:
            raise InputDataError(f"test {test_id} has no can_log", path=path, hint="name its CAN log")
        date = t.get("date")
        if date is not None and not isinstance(date, dt.date):
            raise InputDataError(f"key '{where}date' must be a TOML date like 2009-02-17", path=path)
        tests.append(TestEntry(id=test_id, kind=kind, date=date, cycle=t.get("cycle"), **files))
    return Manifest(name=need(campaign, "name", "campaign."), vehicle=need(campaign, "vehicle", "campaign."),
                    dbc=need(campaign, "dbc", "campaign."), track=need(campaign, "track", "campaign."),
                    vane_offset_deg=vane, tests=tuple(tests), path=path)


__all__ = ["Manifest", "TestEntry", "load_manifest"]
