"""A channel map (``fmtvproc.config.channels``) applied to a J1939 decode (issue 21): each canonical channel from
the first of its sources that the DBC has and the log carries, scaled to the channel's unit.

:func:`plan` finds the map's sources in a database once per log; :func:`apply` renames and scales the decoded
series of each chunk. A source by PGN and SPN is the DBC signal with that SPN (its SPN attribute, or for a §3 row
its layout, ``fmtvproc.j1939.prepare_database``); by name, the DBC's ``MESSAGE.SIGNAL``. Pure."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from fmtvproc import j1939
from fmtvproc.config.channels import ChannelMap, ChannelSource
from fmtvproc.errors import ConfigError
from fmtvproc.units import CANONICAL_UNITS

_STATE_COLUMNS = frozenset(c.column for c in j1939.CANONICAL_SIGNALS if c.is_state)
_CAN_COLUMNS = frozenset(c.column for c in j1939.CANONICAL_SIGNALS)


@dataclass(frozen=True)
class ChannelPlan:
    """The map's sources found in one database: column -> ((signal spec, source), ...) in the map's order."""

    channel_map: ChannelMap
    columns: dict
    #: PGN -> the source address the map asks for its frames (given to ``j1939.decode``)
    source_addresses: dict
    #: what the map names that the database does not have
    notes: tuple[str, ...]

    def describe(self, column: str) -> str:
        if not self.channel_map.sources(column):
            return self.channel_map.describe(column)
        return f"{self.channel_map.describe(column)}, channel map {self.channel_map.name}"


def _find(db: j1939.J1939Database, src: ChannelSource) -> j1939.SignalSpec | None:
    for spec in db.signals:
        if src.signal is not None:
            if f"{spec.message}.{spec.signal}" == src.signal:
                return spec
        elif spec.pgn == src.pgn and spec.spn == src.spn:
            return spec
    return None


def plan(db: j1939.J1939Database, channel_map: ChannelMap) -> ChannelPlan:
    """Find the map's sources in ``db``; ConfigError for a channel the CAN bus cannot give or two sources of
    one PGN from different senders."""
    columns, addresses, notes = {}, {}, []
    for column, sources in channel_map.channels.items():
        if column not in _CAN_COLUMNS:
            raise ConfigError(f"'{column}' does not come from the CAN bus", path=channel_map.path, key=column,
                              hint="a channel map names the J1939 channels of docs/contract.md §3")
        found = []
        for src in sources:
            spec = _find(db, src)
            if spec is None:
                notes.append(f"channel map {channel_map.name}: {column} from {src.describe()}: not in the DBC")
                continue
            if src.source_address is not None:
                if addresses.get(spec.pgn, src.source_address) != src.source_address:
                    raise ConfigError(f"PGN {spec.pgn} is asked from two source addresses", path=channel_map.path,
                                      key=column, hint="take each PGN from one sender")
                addresses[spec.pgn] = src.source_address
            found.append((spec, src))
        columns[column] = tuple(found)
    return ChannelPlan(channel_map, columns, addresses, tuple(notes))


def _as_channel(series: j1939.SignalSeries, column: str, src: ChannelSource) -> j1939.SignalSeries:
    values = series.values
    if src.scale != 1.0 or src.offset != 0.0:
        values = values * src.scale + src.offset
    if series.key == column and series.column == column and values is series.values:
        return series
    return replace(series, key=column, column=column, unit=CANONICAL_UNITS[column], values=values,
                   is_state=column in _STATE_COLUMNS, chosen_by=f"{series.chosen_by}; {src.describe()} (channel map)")


def apply(decoded: j1939.DecodedSignals, channel_plan: ChannelPlan) -> j1939.DecodedSignals:
    """The decode with its canonical channels as the map gives them: each from its first source with a valid
    sample in this chunk; canonical series the map does not take are left out, other DBC signals kept. The
    series keep their order in the decode."""
    chosen: dict[str, list[tuple[str, ChannelSource]]] = {}
    for column, candidates in channel_plan.columns.items():
        for spec, src in candidates:
            s = decoded.series.get(spec.key)
            if s is not None and bool(np.any(s.valid)):
                chosen.setdefault(spec.key, []).append((column, src))
                break
    out = {}
    for key, s in decoded.series.items():
        for column, src in chosen.get(key, ()):
            out[column] = _as_channel(s, column, src)
        if s.column is None and key not in out:
            out[key] = s
    if list(out) == list(decoded.series) and all(out[k] is decoded.series[k] for k in out):
        return decoded
    return replace(decoded, series=out)
