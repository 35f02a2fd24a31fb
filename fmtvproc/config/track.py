"""Track config: elevation and grade over lap distance (study §4.5)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType

import numpy as np

from fmtvproc.config.registry import resolve
from fmtvproc.config.toml_node import Node


@dataclass(frozen=True, eq=False)
class Track:
    """An oval as a piecewise-linear elevation profile [m] over lap distance [m]; lap distance 0 is point A.

    Segments in driving order: A-B straight (level), B-C curve (uphill), C-D straight (level), D-A curve
    (downhill), each curve a half circle of the configured radius (study §4.5)."""

    name: str
    description: str
    verify: str
    straight_length_m: float
    curve_radius_m: float
    curve_grade: float  # rise per run [-]
    ab_compass_heading_deg: float  # compass heading of straight A->B [deg]: turns station wind into the track frame
    coastdown_start_points: tuple[str, ...]
    provenance: MappingProxyType
    path: Path
    lap_direction: str = "counterclockwise"  # seen from above: counterclockwise laps turn left through the curves

    @property
    def curve_length_m(self) -> float:
        return math.pi * self.curve_radius_m

    @property
    def lap_length_m(self) -> float:
        return 2.0 * (self.straight_length_m + self.curve_length_m)

    @property
    def point_distance_m(self) -> dict[str, float]:
        """Lap distance [m] of the points A, B, C, D."""
        s, c = self.straight_length_m, self.curve_length_m
        return {"A": 0.0, "B": s, "C": s + c, "D": 2 * s + c}

    def profile(self) -> tuple[np.ndarray, np.ndarray]:
        """Lap distance [m] and elevation [m] of the profile's vertices over one lap, A to A."""
        p = self.point_distance_m
        rise = self.curve_grade * self.curve_length_m
        distance = np.array([p["A"], p["B"], p["C"], p["D"], self.lap_length_m])
        elevation = np.array([0.0, 0.0, rise, rise, 0.0])
        return distance, elevation

    def heading_deg(self, lap_distance_m) -> np.ndarray:
        """Vehicle heading [deg, clockwise seen from above] in the track frame at lap distance [m]: 0 along A->B,
        turning through the curves to 180 on C->D (driving order A-B-C-D): left (the heading falling) on a
        counterclockwise lap, right on a clockwise one. Add ``ab_compass_heading_deg`` for a compass heading."""
        s = np.mod(np.asarray(lap_distance_m, float), self.lap_length_m)
        p = self.point_distance_m
        c = self.curve_length_m
        turn = -1.0 if self.lap_direction == "counterclockwise" else 1.0
        h = np.zeros_like(s)
        on_bc = (s >= p["B"]) & (s < p["C"])
        on_cd = (s >= p["C"]) & (s < p["D"])
        on_da = s >= p["D"]
        h[on_bc] = turn * 180.0 * (s[on_bc] - p["B"]) / c
        h[on_cd] = turn * 180.0
        h[on_da] = turn * (180.0 + 180.0 * (s[on_da] - p["D"]) / c)
        return np.mod(h, 360.0)

    def elevation_m(self, lap_distance_m) -> np.ndarray:
        """Elevation [m] above point A at lap distance [m] (any distance; laps wrap)."""
        distance, elevation = self.profile()
        return np.interp(np.mod(lap_distance_m, self.lap_length_m), distance, elevation)

    def grade_pct(self, lap_distance_m) -> np.ndarray:
        """Grade dh/ds [%] at lap distance [m]: +100/42 on B-C, −100/42 on D-A, 0 on the straights."""
        distance, elevation = self.profile()
        slopes = np.diff(elevation) / np.diff(distance)
        s = np.mod(np.asarray(lap_distance_m, dtype=float), self.lap_length_m)
        segment = np.clip(np.searchsorted(distance, s, side="right") - 1, 0, len(slopes) - 1)
        return 100.0 * slopes[segment]


#: which way the laps turn seen from above (the first is the default when a track does not say)
LAP_DIRECTIONS = ("counterclockwise", "clockwise")


def load_track(ref: str | Path, *, referenced_from: Path | None = None) -> Track:
    path = resolve("tracks", ref, referenced_from=referenced_from)
    root = Node.from_file(path)
    name = root.string("name")
    description = root.string("description")
    verify = root.string("verify", sourced=True)
    layout = root.child("layout")
    straight = layout.number("straight_length_m", positive=True)
    radius = layout.number("curve_radius_m", positive=True)
    run_per_rise = layout.number("curve_slope_run_per_rise", min=1.0)
    ab_heading = layout.number("ab_compass_heading_deg", min=0.0, max=360.0)
    direction = layout.string("lap_direction", choices=LAP_DIRECTIONS, optional=True, sourced=True,
                              default=LAP_DIRECTIONS[0])
    cd = root.child("coastdown")
    starts = cd.strings("start_points")
    for p in starts:
        if p not in ("A", "B", "C", "D"):
            cd.error("start_points", f"'{p}' is not one of the points A, B, C, D")
    root.finish()
    return Track(name=name, description=description, verify=verify, straight_length_m=straight,
                 curve_radius_m=radius, curve_grade=1.0 / run_per_rise,
                 ab_compass_heading_deg=ab_heading, coastdown_start_points=starts,
                 provenance=MappingProxyType(root.provenance), path=path, lap_direction=direction)
