"""The campaign manifest (docs/contract.md §2): the campaign's vehicle, DBC and track, and its tests."""

from __future__ import annotations

import datetime as dt
import math
import os
import re
from dataclasses import dataclass
from pathlib import Path

from fmtvproc.config.toml_node import read_toml
from fmtvproc.errors import InputDataError

KINDS = ("drive_cycle", "coastdown")
# a test id names files (decoded/<id>.parquet, runs/<id>_runNN.parquet): letters, digits, '_', '-', '.', starting
# with a letter or digit, at most 64 characters, so that it can never be a path, a glob or a hidden file
TEST_ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}")
TEST_ID_RULE = "letters, digits, '_', '-' and '.', starting with a letter or digit, at most 64 characters"


def check_test_id(test_id: str, *, path: Path | None = None) -> str:
    """``test_id`` if it is a valid test id (``TEST_ID``), else an InputDataError naming the rule."""
    if not isinstance(test_id, str) or not TEST_ID.fullmatch(test_id):
        raise InputDataError(f"test id {test_id!r} is not a valid id", path=path,
                             hint=f"use {TEST_ID_RULE}")
    return test_id


def inside_folder(folder: Path, name: str, *, what: str, path: Path, allow_outside: bool = False) -> Path:
    """``folder / name``, refused when the name leads outside the folder (an absolute path or '..'), unless
    ``allow_outside``. The check is on the written name, so a symbolic link inside the folder is allowed."""
    f = folder / name
    if not allow_outside:
        inside = os.path.normpath(os.path.join(os.path.abspath(folder), name))
        if Path(name).is_absolute() or os.path.commonpath([inside, os.path.abspath(folder)]) != \
                os.path.abspath(folder):
            raise InputDataError(f"{what} '{name}' lies outside the campaign folder", path=path,
                                 hint="copy or link the file into the campaign folder, or set "
                                      "[campaign] files_outside = true")
    return f


@dataclass(frozen=True)
class TestEntry:
    id: str
    kind: str
    date: dt.date | None
    can_log: Path | None
    lapdaq: Path | None
    weather: Path | None
    cycle: str | None
    #: the bus of the CAN log to decode, as the log labels it (None: the one that carries the DBC's messages)
    bus: str | None = None


@dataclass(frozen=True)
class Manifest:
    name: str
    vehicle: str
    dbc: str
    track: str
    vane_offset_deg: float
    tests: tuple[TestEntry, ...]
    path: Path
    files_outside: bool = False
    model: str | None = None  # the truck's analysis model (configs/models); None: the one its vehicle names
    channels: str | None = None  # its channel map (configs/channels); None: the study truck's

    @property
    def folder(self) -> Path:
        return self.path.parent


def _bus(table: dict, where: str, path: Path) -> str | None:
    """A ``bus`` key: the label of a CAN log's bus as text (``bus = 2`` and ``bus = "2"`` are the same bus)."""
    value = table.get("bus")
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, str | int) or (isinstance(value, int) and value < 0) \
            or str(value).strip() == "":
        raise InputDataError(f"key '{where}bus' must be a bus as the CAN log labels it, got {value!r}", path=path,
                             hint="e.g. bus = \"can1\" (candump) or bus = 2 (ASC, BLF, TRC, MF4)")
    return str(value)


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
        raise InputDataError("no [campaign] table", path=path, hint="see docs/contract.md §2 for the manifest layout")
    installation = data.get("installation", {})
    vane = installation.get("vane_offset_deg", 180.0) if isinstance(installation, dict) else 180.0
    if isinstance(vane, bool) or not isinstance(vane, int | float) or not math.isfinite(vane):
        raise InputDataError(f"key 'installation.vane_offset_deg' must be a finite number of degrees, got {vane!r}",
                             path=path, hint="give the anemometer vane's offset, e.g. vane_offset_deg = 180.0")
    vane = float(vane)
    model = campaign.get("model")
    if model is not None and (not isinstance(model, str) or not model):
        raise InputDataError(f"key 'campaign.model' must be a model config's name, got {model!r}", path=path,
                             hint="name a config under configs/models, e.g. model = \"my_truck\"")
    channels = campaign.get("channels")
    if channels is not None and (not isinstance(channels, str) or not channels):
        raise InputDataError(f"key 'campaign.channels' must be a channel map's name, got {channels!r}", path=path,
                             hint="name a config under configs/channels, e.g. channels = \"my_truck\"")
    outside = campaign.get("files_outside", False)
    if not isinstance(outside, bool):
        raise InputDataError(f"key 'campaign.files_outside' must be true or false, got {outside!r}", path=path)
    campaign_bus = _bus(campaign, "campaign.", path)
    tests = []
    raw_tests = data.get("test")
    if not isinstance(raw_tests, list) or not raw_tests:
        raise InputDataError("no [[test]] entries", path=path, hint="list the campaign's tests as [[test]] tables")
    seen = set()
    for i, t in enumerate(raw_tests):
        where = f"test[{i}]."
        if not isinstance(t, dict):
            raise InputDataError(f"test[{i}] is not a table", path=path, hint="list the tests as [[test]] tables")
        test_id = check_test_id(need(t, "id", where), path=path)
        if test_id in seen:
            raise InputDataError(f"test id '{test_id}' appears twice", path=path, hint="give each test its own id")
        seen.add(test_id)
        kind = need(t, "kind", where)
        if kind not in KINDS:
            raise InputDataError(f"key '{where}kind' is '{kind}', expected one of {', '.join(KINDS)}", path=path)
        files = {}
        for key in ("can_log", "lapdaq", "weather"):
            if key in t:
                f = inside_folder(path.parent, need(t, key, where), what=f"{key} file of test {test_id}", path=path,
                                  allow_outside=outside)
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
        cycle = t.get("cycle")
        if cycle is not None and not isinstance(cycle, str):
            raise InputDataError(f"key '{where}cycle' must be a cycle name, got {cycle!r}", path=path)
        test_bus = _bus(t, where, path)
        tests.append(TestEntry(id=test_id, kind=kind, date=date, cycle=cycle,
                               bus=test_bus if test_bus is not None else campaign_bus, **files))
    return Manifest(name=need(campaign, "name", "campaign."), vehicle=need(campaign, "vehicle", "campaign."),
                    dbc=need(campaign, "dbc", "campaign."), track=need(campaign, "track", "campaign."),
                    vane_offset_deg=vane, tests=tuple(tests), path=path, files_outside=outside, model=model,
                    channels=channels)


__all__ = ["TEST_ID", "TEST_ID_RULE", "Manifest", "TestEntry", "check_test_id", "inside_folder", "load_manifest"]
