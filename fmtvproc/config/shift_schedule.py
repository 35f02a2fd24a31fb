"""Speed-based shift schedules (study §4.4, Figures 28, 37, 39, 41, 48, 50), checked for order on load.

A schedule maps each gear pair to the vehicle speed [km/h] at which the shift is requested: up ``g -> g+1``
and down ``g+1 -> g``. It is refused unless upshift speeds rise with gear, downshift speeds rise with gear, and
each downshift lies below the upshift of the same pair (otherwise the gearbox hunts between the two gears).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType

from fmtvproc.config.registry import resolve
from fmtvproc.config.toml_node import Node
from fmtvproc.errors import ConfigError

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
                         provenance=MappingProxyType(root.provenance), path=path)
