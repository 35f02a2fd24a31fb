"""Frames in bulk: the common currency of the CAN log readers, writers and the J1939 decoder."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: the label of a log's one bus when its format names none (TRC before 2.1, frames built in code)
NO_BUS = ""


@dataclass(frozen=True, eq=False)
class FrameArrays:
    """``n`` CAN frames as parallel arrays.

    timestamp_s : float64 [s], as the log gives it (epoch or relative; see ``epoch``)
    can_id : uint32, the arbitration id (29-bit for extended frames, 11-bit otherwise)
    extended : bool, True for 29-bit identifiers
    dlc : uint8, data length 0..8
    data : uint8, shape (n, 8), payload bytes zero-padded past ``dlc``
    epoch : True when the timestamps are seconds since 1970-01-01 UTC
    channel : uint16, the bus of each frame as an index into ``buses`` (zeros when not given)
    buses : the buses' labels as the log writes them: the interface of candump (``can0``), the channel number of
        ASC, BLF, TRC 2.1 and MF4 (``1``, counted from 1 as the files and asammdf count them; python-can's readers
        count ASC and BLF channels from 0); ``NO_BUS`` where the format names none. Frames of two buses are never
        one stream: a decoder takes one bus (:meth:`on_bus`).
    """

    timestamp_s: np.ndarray
    can_id: np.ndarray
    extended: np.ndarray
    dlc: np.ndarray
    data: np.ndarray
    epoch: bool = False
    channel: np.ndarray | None = None
    buses: tuple[str, ...] = (NO_BUS,)

    def __post_init__(self):
        n = self.timestamp_s.shape[0]
        if self.channel is None:
            object.__setattr__(self, "channel", np.zeros(n, np.uint16))
        if not (self.can_id.shape == (n,) and self.extended.shape == (n,) and self.dlc.shape == (n,)
                and self.data.shape == (n, 8) and self.channel.shape == (n,)):
            raise ValueError("FrameArrays fields disagree in length or shape")
        if not self.buses or len(set(self.buses)) != len(self.buses):
            raise ValueError(f"FrameArrays bus labels must be distinct and at least one, got {self.buses!r}")
        if n and int(self.channel.max()) >= len(self.buses):
            raise ValueError("FrameArrays channel index beyond its bus labels")

    def __len__(self) -> int:
        return int(self.timestamp_s.shape[0])

    @classmethod
    def empty(cls, epoch: bool = False) -> FrameArrays:
        return cls(np.zeros(0), np.zeros(0, np.uint32), np.zeros(0, bool), np.zeros(0, np.uint8),
                   np.zeros((0, 8), np.uint8), epoch)

    @classmethod
    def concat(cls, parts: list[FrameArrays]) -> FrameArrays:
        """The parts one after the other; their buses are matched by label."""
        if not parts:
            return cls.empty()
        labels = list(parts[0].buses)
        channels = []
        for p in parts:
            for b in p.buses:
                if b not in labels:
                    labels.append(b)
            remap = np.array([labels.index(b) for b in p.buses], np.uint16)
            channels.append(remap[p.channel])
        return cls(np.concatenate([p.timestamp_s for p in parts]), np.concatenate([p.can_id for p in parts]),
                   np.concatenate([p.extended for p in parts]), np.concatenate([p.dlc for p in parts]),
                   np.concatenate([p.data for p in parts]), parts[0].epoch, np.concatenate(channels), tuple(labels))

    def select(self, mask) -> FrameArrays:
        return FrameArrays(self.timestamp_s[mask], self.can_id[mask], self.extended[mask], self.dlc[mask],
                           self.data[mask], self.epoch, self.channel[mask], self.buses)

    def bus_of(self) -> np.ndarray:
        """Each frame's bus label (an object array; for reports and tests, not the hot path)."""
        return np.asarray(self.buses, object)[self.channel]

    def bus_counts(self) -> dict[str, int]:
        """Frames per bus label, buses without frames left out."""
        counts = np.bincount(self.channel, minlength=len(self.buses))
        return {b: int(c) for b, c in zip(self.buses, counts, strict=True) if c}

    def bus_numbers(self) -> np.ndarray:
        """Each frame's bus as a number from 1, for the formats that number their buses (ASC, BLF, TRC, MF4): a
        label of digits as itself, NO_BUS as 1, any other label (a candump interface) by its order among the
        buses' labels that are not numbers (can0 -> 1, can1 -> 2)."""
        named = [b for b in self.buses if not b.isdigit() and b != NO_BUS]
        table = np.array([int(b) if b.isdigit() else 1 if b == NO_BUS else named.index(b) + 1 for b in self.buses],
                         np.uint16)
        return table[self.channel]

    def bus_interfaces(self) -> list[tuple[str, np.ndarray]]:
        """(interface name, frames on it) for candump: a label that names an interface as itself, a bus number n
        as ``can{n-1}``, NO_BUS as can0."""
        out = []
        for code, b in enumerate(self.buses):
            name = "can0" if b == NO_BUS else f"can{int(b) - 1}" if b.isdigit() else b
            out.append((name, self.channel == code))
        return out

    def on_bus(self, label: str) -> FrameArrays:
        """The frames of one bus (none if the log has no such bus)."""
        if label not in self.buses:
            return self.select(np.zeros(len(self), bool))
        if len(self.buses) == 1:
            return self
        return self.select(self.channel == self.buses.index(label))
