"""Speed-based shift schedules (study §4.4, Figures 28, 37, 39, 41, 48, 50), checked for order on load.

A schedule maps each gear pair to the vehicle speed [km/h] at which the shift is requested: up ``g -> g+1``
and down ``g+1 -> g``. It is refused unless upshift speeds rise with gear, downshift speeds rise with gear, and
each downshift lies below the upshift of the same pair (otherwise the gearbox hunts between the two gears).

The optimizer tables (Figures 39, 41, 48, 50) also print the engine speed [rpm] of each shift; a schedule may
carry that column in ``[printed_rpm.up]`` / ``[printed_rpm.down]``, and :func:`printed_rpm_errors` tells how
well a reading (gear ratio set, overall axle ratio) reproduces it (docs/transmission_ratios.md).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING

from fmtvproc.config.registry import resolve
from fmtvproc.config.toml_node import Node
from fmtvproc.constants import NV_CONSTANT
from fmtvproc.errors import ConfigError

if TYPE_CHECKING:
    from fmtvproc.config.transmission import TransmissionConfig
    from fmtvproc.config.vehicle import VehicleConfig

_PAIR = re.compile(r"^(\d+)-(\d+)$")


@dataclass(frozen=True, eq=False)
class ShiftSchedule:
    """Up/down shift speeds [km/h] per gear pair, for one transmission at one overall axle ratio."""

    name: str
    description: str
    transmission: str
    up_kph: MappingProxyType  # (g, g+1) -> speed
    down_kph: MappingProxyType  # (g+1, g) -> speed
    axle_ratio_overall: float
    rpm_column_axle_ratio_overall: float | None
    as_printed: bool
    provenance: MappingProxyType
    path: Path
    # the figure's rpm column as printed [rpm], same keys as up_kph / down_kph; empty when the file has none
    printed_up_rpm: MappingProxyType = field(default_factory=lambda: MappingProxyType({}))  # (g, g+1) -> rpm
    printed_down_rpm: MappingProxyType = field(default_factory=lambda: MappingProxyType({}))  # (g+1, g) -> rpm

    @property
    def gears(self) -> tuple[int, ...]:
        """The gears the schedule uses, lowest (the launch gear) first; gears outside it are skipped."""
        used = {g for pair in self.up_kph for g in pair} | {g for pair in self.down_kph for g in pair}
        return tuple(sorted(used))

    @property
    def launch_gear(self) -> int:
        return self.gears[0]


def order_problems(up_kph: dict, down_kph: dict) -> list[str]:
    """What breaks the order rule, one text per offending pair (empty when the schedule is ordered)."""
    problems = []
    ups = sorted(up_kph.items())
    for (pair_a, v_a), (pair_b, v_b) in zip(ups, ups[1:], strict=False):
        if v_b <= v_a:
            problems.append(f"up {pair_a[0]}-{pair_a[1]} {v_a} km/h is not below up {pair_b[0]}-{pair_b[1]} {v_b} km/h")
    downs = sorted(down_kph.items(), key=lambda item: item[0][1])
    for (pair_a, v_a), (pair_b, v_b) in zip(downs, downs[1:], strict=False):
        if v_b <= v_a:
            problems.append(f"down {pair_a[0]}-{pair_a[1]} {v_a} km/h is not below down {pair_b[0]}-{pair_b[1]} "
                            f"{v_b} km/h")
    for (low, high), v_up in ups:
        v_down = down_kph.get((high, low))
        if v_down is not None and v_down >= v_up:
            problems.append(f"down {high}-{low} {v_down} km/h is not below up {low}-{high} {v_up} km/h")
    return problems


def _pairs(node: Node, direction: str) -> dict:
    pairs = {}
    for key in node.data_keys():
        match = _PAIR.match(key)
        if not match:
            node.error(key, "is not a gear pair like \"2-3\"")
        a, b = int(match.group(1)), int(match.group(2))
        if direction == "up" and b != a + 1:
            node.error(key, "an upshift goes to the next gear up (g-(g+1))")
        if direction == "down" and b != a - 1:
            node.error(key, "a downshift goes to the next gear down ((g+1)-g)")
        pairs[(a, b)] = node.number(key, positive=True)
    if not pairs:
        node.error("", "has no shift speeds")
    return pairs


def _printed_rpm(node: Node | None, up_kph: dict, down_kph: dict) -> tuple[dict, dict]:
    """The optional ``[printed_rpm]`` tables; each pair must be one of the speed tables of its direction."""
    if node is None:
        return {}, {}
    tables = {}
    for direction, speeds in (("up", up_kph), ("down", down_kph)):
        child = node.child(direction, optional=True)
        pairs = {} if child is None else _pairs(child, direction)
        for (a, b) in pairs:
            if (a, b) not in speeds:
                child.error(f"{a}-{b}", f"printed rpm for a {direction}shift {a}-{b} that the "
                                        f"{direction}_kph table does not have",
                            hint=f"add \"{a}-{b}\" to [{direction}_kph] or drop it from [{child.prefix}]")
        tables[direction] = pairs
    if not tables["up"] and not tables["down"]:
        node.error("", "has neither an [up] nor a [down] table",
                   hint=f"add [{node.prefix}.up] / [{node.prefix}.down] or drop the table")
    return tables["up"], tables["down"]


def load_shift_schedule(ref: str | Path, *, as_printed: bool = False) -> ShiftSchedule:
    """Load a schedule and check its order.

    ``as_printed=True`` takes the ``[as_printed]`` tables instead (the study's table exactly as published, e.g.
    §4.4 whose 3-4/4-5 upshifts are transposed) and skips the order check: an explicit choice, never a default.
    """
    path = resolve("shift_schedules", ref)
    root = Node.from_file(path)
    name = root.string("name")
    description = root.string("description")
    transmission = root.string("transmission")
    axle = root.child("axle")
    ratio = axle.number("ratio_overall", positive=True)
    rpm_ratio = axle.number("rpm_column_ratio_overall", positive=True, optional=True)
    printed = root.child("as_printed", optional=True)
    if as_printed and printed is None:
        raise ConfigError("has no [as_printed] table", path=path, key="as_printed",
                          hint="drop the as-printed option: this schedule is entered as printed")
    up = _pairs(root.child("up_kph"), "up")
    down = _pairs(root.child("down_kph"), "down")
    if printed is not None:
        printed_up = _pairs(printed.child("up_kph"), "up")
        printed_down = _pairs(printed.child("down_kph"), "down")
        if as_printed:
            up, down = printed_up, printed_down
    rpm_up, rpm_down = _printed_rpm(root.child("printed_rpm", optional=True), up, down)
    root.finish()
    if not as_printed:
        problems = order_problems(up, down)
        if problems:
            raise ConfigError(f"shift schedule out of order: {'; '.join(problems)}", path=path, key="up_kph",
                              hint="upshift and downshift speeds must rise with gear and each downshift must lie "
                                   "below its upshift; correct the table")
    return ShiftSchedule(name=name, description=description, transmission=transmission,
                         up_kph=MappingProxyType(up), down_kph=MappingProxyType(down), axle_ratio_overall=ratio,
                         rpm_column_axle_ratio_overall=rpm_ratio, as_printed=as_printed,
                         provenance=MappingProxyType(root.provenance), path=path,
                         printed_up_rpm=MappingProxyType(rpm_up), printed_down_rpm=MappingProxyType(rpm_down))


def printed_rpm_errors(schedule: ShiftSchedule, transmission: TransmissionConfig, vehicle: VehicleConfig,
                       axle_ratio_overall: float) -> list[dict]:
    """How far one reading of the driveline is from the schedule's printed rpm column, row by row.

    The engine speed of each printed row (study §7.1 Figures 39, 41; §7.3 Figures 48, 50) is predicted from its
    shift speed with study §7.3's relation (NV_CONSTANT = 2652.5824, the study's unit-conversion constant)

        rpm = V [km/h] × NV_CONSTANT × R_gear × R_transfer × R_rear_TC × R_axle / R_R [mm]

    in the gear shifted **out of** (an upshift 5-6 and a downshift 6-5 are read in 5th and 6th); see
    docs/transmission_ratios.md. Nothing is checked against ``schedule.transmission``: the point is to try other
    readings (e.g. ``zf_astronic_12_fig6`` against ``zf_astronic_12_implied``, axle 7.8 / 3.766 / 4.50).

    Parameters
    ----------
    schedule : a schedule with ``printed_up_rpm`` / ``printed_down_rpm`` (none gives an empty list).
    transmission : the gear ratio set to read the rows with [-].
    vehicle : transfer case and rear transfer case ratios [-] and rolling radius ``rolling_radius_m`` [m].
    axle_ratio_overall : overall axle ratio, final drive × wheel end [-] (e.g. 7.8, 3.766, 4.50).

    Returns
    -------
    list of dict, upshifts then downshifts in file order, each with ``direction`` ("up"/"down"),
    ``from_gear``, ``to_gear``, ``speed_kph`` [km/h], ``printed_rpm`` [rpm], ``predicted_rpm`` [rpm] and
    ``error_pct`` [%] = 100 × (predicted / printed − 1).
    """
    rows = []
    for direction, printed, speeds in (("up", schedule.printed_up_rpm, schedule.up_kph),
                                       ("down", schedule.printed_down_rpm, schedule.down_kph)):
        for (a, b), rpm in printed.items():
            kph = speeds[(a, b)]
            ratio = vehicle.overall_ratio(transmission.gear_ratio(a), axle_ratio_overall)
            predicted = kph * NV_CONSTANT * ratio / (vehicle.rolling_radius_m * 1000.0)
            rows.append({"direction": direction, "from_gear": a, "to_gear": b, "speed_kph": kph,
                         "printed_rpm": rpm, "predicted_rpm": predicted, "error_pct": 100.0 * (predicted / rpm - 1.0)})
    return rows
