"""Channel maps (issue 21): which signal of a truck's J1939 bus gives each canonical channel of the decoded table.

``configs/channels/<name>.toml`` lists, for each canonical channel (docs/contract.md §4), where it comes from, in
order: the first source the log carries is used, the next ones are fallbacks. A source is a signal of the DBC,
named by its PGN and SPN (``pgn = 65265, spn = 84``: found by the DBC's SPN attribute, or for a docs/contract.md
§3 row by its layout) or by name (``signal = "TCO1.TachographVehicleSpeed"``), with an optional source address
(only that sender's frames) and a scale and offset from the signal's physical value to the channel's unit
(km/h per rpm of an output shaft speed, say), each with where its value comes from::

    name = "my_truck"
    description = "a truck without CCVS: speed from the transmission's output shaft"
    source = "the truck's DBC and its axle ratio and tyre"

    [[vehicle_speed_kph]]
    pgn = 65265
    spn = 84                          # CCVS wheel-based speed, where a log has it

    [[vehicle_speed_kph]]
    pgn = 61442
    spn = 191                         # ETC1 output shaft speed [rpm]
    scale = { value = 0.02992, source = "2 pi r_dyn / axle ratio, 3.6 km/h per m/s, 60 s/min" }

    [[fuel_rate_lph]]
    pgn = 65266
    spn = 183
    source_address = 0                # the engine's LFE only

A channel the map does not name is not decoded. ``fmtv_m1078`` is the study truck's map: docs/contract.md §3 row
by row. Pure: a file in, a :class:`ChannelMap` out; the decoder (``fmtvproc.j1939.channel_plan``) finds the
sources in a DBC.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType

from fmtvproc.config.registry import resolve
from fmtvproc.config.toml_node import Node
from fmtvproc.units import CANONICAL_UNITS

#: the study truck's map, the default of a campaign and of a bare log
DEFAULT_CHANNEL_MAP = "fmtv_m1078"
#: keys of a map file that are not channels
_HEAD = ("name", "description", "source", "assumed", "note")


@dataclass(frozen=True)
class ChannelSource:
    """One place a channel may come from (see the module docstring)."""

    pgn: int | None
    spn: int | None
    signal: str | None  # "MESSAGE.SIGNAL" of the DBC
    source_address: int | None = None
    scale: float = 1.0
    offset: float = 0.0

    def describe(self) -> str:
        what = self.signal if self.signal else f"PGN {self.pgn} SPN {self.spn}"
        if self.source_address is not None:
            what += f" from 0x{self.source_address:02X}"
        if self.scale != 1.0 or self.offset != 0.0:
            what += f" x {self.scale:g}" + (f" {self.offset:+g}" if self.offset else "")
        return what


@dataclass(frozen=True, eq=False)
class ChannelMap:
    name: str
    description: str
    channels: MappingProxyType  # canonical column -> tuple[ChannelSource, ...] in order of preference
    provenance: MappingProxyType
    path: Path

    def sources(self, column: str) -> tuple[ChannelSource, ...]:
        return self.channels.get(column, ())

    def describe(self, column: str) -> str:
        """Where the map takes a channel from, for messages: 'PGN 65265 SPN 84, else PGN 61442 SPN 191 x 0.03'."""
        got = self.sources(column)
        return ", else ".join(s.describe() for s in got) if got else f"not in the channel map {self.name}"


def _source(node: Node) -> ChannelSource:
    signal = node.string("signal", optional=True)
    pgn = node.number("pgn", min=0, max=0x3FFFF, integer=True, optional=True) if node.has("pgn") else None
    spn = node.number("spn", min=0, max=524287, integer=True, optional=True) if node.has("spn") else None
    if signal is None and (pgn is None or spn is None):
        node.error("", "a channel's source needs pgn and spn, or signal = \"MESSAGE.SIGNAL\"")
    if signal is not None and (pgn is not None or spn is not None):
        node.error("signal", "give the source by pgn and spn or by signal, not both")
    if signal is not None and signal.count(".") != 1:
        node.error("signal", f"must be MESSAGE.SIGNAL as the DBC names them, got {signal!r}")
    address = node.number("source_address", min=0, max=253, integer=True, optional=True) \
        if node.has("source_address") else None
    scale = node.number("scale", optional=True, default=1.0) if node.has("scale") else 1.0
    if scale == 0.0:
        node.error("scale", "must not be zero")
    offset = node.number("offset", optional=True, default=0.0) if node.has("offset") else 0.0
    return ChannelSource(None if pgn is None else int(pgn), None if spn is None else int(spn), signal,
                         None if address is None else int(address), float(scale), float(offset))


def load_channel_map(ref: str | Path) -> ChannelMap:
    """A channel map by name (configs/channels/<name>.toml) or path; ConfigError naming the file and key."""
    path = resolve("channels", ref)
    root = Node.from_file(path)
    name = root.string("name")
    description = root.string("description")
    channels = {}
    for column in root.data_keys():
        if column in _HEAD:
            continue
        if column not in CANONICAL_UNITS:
            root.error(column, f"'{column}' is not a canonical channel",
                       hint="name a channel of docs/contract.md §4, e.g. vehicle_speed_kph")
        channels[column] = tuple(_source(n) for n in root.children(column))
    if not channels:
        root.error("", "names no channel", hint="add a [[vehicle_speed_kph]] table with its pgn and spn")
    root.finish()
    return ChannelMap(name=name, description=description, channels=MappingProxyType(channels),
                      provenance=MappingProxyType(root.provenance), path=path)
