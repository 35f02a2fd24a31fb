"""Frames in bulk: the common currency of the CAN log readers, writers and the J1939 decoder."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, eq=False)
class FrameArrays:
    """``n`` CAN frames as parallel arrays.

    timestamp_s : float64 [s], as the log gives it (epoch or relative; see ``epoch``)
    can_id : uint32, the arbitration id (29-bit for extended frames, 11-bit otherwise)
    extended : bool, True for 29-bit identifiers
    dlc : uint8, data length 0..8
    data : uint8, shape (n, 8), payload bytes zero-padded past ``dlc``
    epoch : True when the timestamps are seconds since 1970-01-01 UTC
    """

    timestamp_s: np.ndarray
    can_id: np.ndarray
    extended: np.ndarray
    dlc: np.ndarray
    data: np.ndarray
    epoch: bool = False

    def __post_init__(self):
        n = self.timestamp_s.shape[0]
        if not (self.can_id.shape == (n,) and self.extended.shape == (n,) and self.dlc.shape == (n,)
                and self.data.shape == (n, 8)):
            raise ValueError("FrameArrays fields disagree in length or shape")

    def __len__(self) -> int:
        return int(self.timestamp_s.shape[0])

    @classmethod
    def empty(cls, epoch: bool = False) -> FrameArrays:
        return cls(np.zeros(0), np.zeros(0, np.uint32), np.zeros(0, bool), np.zeros(0, np.uint8),
                   np.zeros((0, 8), np.uint8), epoch)

    @classmethod
    def concat(cls, parts: list[FrameArrays]) -> FrameArrays:
        if not parts:
            return cls.empty()
        return cls(np.concatenate([p.timestamp_s for p in parts]), np.concatenate([p.can_id for p in parts]),
                   np.concatenate([p.extended for p in parts]), np.concatenate([p.dlc for p in parts]),
                   np.concatenate([p.data for p in parts]), parts[0].epoch)

    def select(self, mask) -> FrameArrays:
        return FrameArrays(self.timestamp_s[mask], self.can_id[mask], self.extended[mask], self.dlc[mask],
                           self.data[mask], self.epoch)
