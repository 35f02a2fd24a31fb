"""A speed-based shift schedule as the simulator takes it: shift speeds by gear, the gears used, the study's
event names (Figures 37-50). The optimizer (``fmtvproc.optimize``) varies it; the fitted campaign
(``fmtvproc.sim.fitted``) reads the measured one into it."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from fmtvproc.errors import UsageError
from fmtvproc.fdr import nv_rpm_per_kph
from fmtvproc.sim.params import SimParams


@dataclass(frozen=True)
class ShiftPoint:
    """One shift of a speed-based schedule: ``direction`` "up" (g -> g+1) or "down" (g -> g-1) out of
    ``from_gear``."""

    direction: str
    from_gear: int

    @property
    def to_gear(self) -> int:
        return self.from_gear + 1 if self.direction == "up" else self.from_gear - 1

    @property
    def label(self) -> str:
        """The study's name of the event: "u5-6", "d6-5" (Figures 39, 41)."""
        return f"{self.direction[0]}{self.from_gear}-{self.to_gear}"


@dataclass(frozen=True, eq=False)
class Schedule:
    """Shift speeds [km/h] by gear: ``up_kph[g-1]`` out of gear g to g+1 (inf: none), ``down_kph[g-1]`` out of
    gear g to g-1 (-inf: none); the truck starts in ``launch_gear`` and never goes above ``top_gear``."""

    up_kph: np.ndarray
    down_kph: np.ndarray
    launch_gear: int
    top_gear: int

    @classmethod
    def of(cls, p: SimParams) -> Schedule:
        return cls(np.array(p.up_kph, float), np.array(p.down_kph, float), int(p.launch_gear), int(p.top_gear))

    @classmethod
    def from_pairs(cls, n_gears: int, up: dict, down: dict) -> Schedule:
        """From ``{(g, g+1): kph}`` and ``{(g+1, g): kph}`` (the shift_schedule config and artifact form)."""
        u, d = np.full(n_gears, np.inf), np.full(n_gears, -np.inf)
        for (a, _b), v in up.items():
            u[a - 1] = float(v)
        for (a, _b), v in down.items():
            d[a - 1] = float(v)
        gears = sorted({g for pair in (*up, *down) for g in pair})
        if not gears or gears[-1] > n_gears:
            raise UsageError(f"schedule gears {gears} do not fit a {n_gears}-speed gearbox",
                             hint="give shift speeds for the gearbox's own gear pairs")
        return cls(u, d, gears[0], gears[-1])

    def points(self) -> list[ShiftPoint]:
        """Upshifts low to high, then downshifts low to high (the study's table order)."""
        ups = [ShiftPoint("up", g) for g in range(self.launch_gear, self.top_gear)]
        downs = [ShiftPoint("down", g) for g in range(self.launch_gear + 1, self.top_gear + 1)]
        return ups + downs

    def speed(self, point: ShiftPoint) -> float:
        table = self.up_kph if point.direction == "up" else self.down_kph
        return float(table[point.from_gear - 1])

    def with_speeds(self, changes: dict) -> Schedule:
        up, down = self.up_kph.copy(), self.down_kph.copy()
        for point, kph in changes.items():
            (up if point.direction == "up" else down)[point.from_gear - 1] = kph
        return Schedule(up, down, self.launch_gear, self.top_gear)

    def apply(self, p: SimParams) -> SimParams:
        return p.with_(up_kph=self.up_kph.copy(), down_kph=self.down_kph.copy(), launch_gear=self.launch_gear,
                       top_gear=self.top_gear)

    def table(self, p: SimParams) -> pd.DataFrame:
        """One row per point: direction, from/to gear, speed [km/h], engine speed [rpm] in the gear shifted
        out of (the study's rpm column) and in the gear shifted into."""
        rows = []
        for pt in self.points():
            v = self.speed(pt)
            rows.append({"event": pt.label, "direction": pt.direction, "from_gear": pt.from_gear,
                         "to_gear": pt.to_gear, "speed_kph": v,
                         "engine_speed_from_rpm": v * nv_rpm_per_kph(p.overall_ratio(pt.from_gear), p.rolling_radius_m),
                         "engine_speed_to_rpm": v * nv_rpm_per_kph(p.overall_ratio(pt.to_gear), p.rolling_radius_m)})
        return pd.DataFrame(rows)
