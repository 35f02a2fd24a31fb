"""Channel names and units (docs/contract.md §4 and §6).

A column's unit follows from its name: the canonical channels of docs/contract.md §4 have fixed units, every other
physical column carries a unit suffix. Ratios, counts and states have no suffix and the unit "".
"""

from __future__ import annotations

import re

#: canonical channel → unit string (docs/contract.md §4, units strings of §6)
CANONICAL_UNITS: dict[str, str] = {
    "time_s": "s", "vehicle_speed_kph": "km/h", "engine_speed_rpm": "rpm", "engine_torque_pct": "%",
    "friction_torque_pct": "%", "engine_torque_nm": "N*m", "demand_torque_pct": "%", "accel_pedal_pct": "%",
    "engine_load_pct": "%", "fuel_rate_lph": "L/h", "fuel_flow_kgph": "kg/h", "gear_selected": "",
    "gear_current": "", "tc_lockup": "", "manifold_pressure_kpa": "kPa", "coolant_temp_c": "degC",
    "wind_speed_rel_kph": "km/h", "wind_yaw_deg": "deg", "lap_distance_m": "m", "grade_pct": "%",
    "ambient_temp_c": "degC", "baro_kpa": "kPa", "rel_humidity_pct": "%",
    "torque_mode": "", "output_shaft_speed_rpm": "rpm", "gear_ratio_actual": "", "reference_torque_nm": "N*m",
}

#: unit suffix → unit string (docs/contract.md §6); longest suffixes are tried first
SUFFIX_UNITS: dict[str, str] = {
    "_s": "s", "_m": "m", "_km": "km", "_kph": "km/h", "_mps": "m/s", "_rpm": "rpm", "_nm": "N*m", "_n": "N",
    "_kw": "kW", "_kg": "kg", "_kgm2": "kg*m2", "_pct": "%", "_deg": "deg", "_c": "degC", "_kpa": "kPa",
    "_lph": "L/h", "_kgph": "kg/h", "_g": "g", "_gpkwh": "g/kWh", "_mpg": "mi/gal",
}
_SUFFIXES_LONGEST_FIRST = sorted(SUFFIX_UNITS, key=len, reverse=True)

#: words that mark a column as physical; such a column needs a unit suffix (the rule of check_artifact.py)
_PHYSICAL_WORDS = re.compile(r"(speed|torque|fuel|pressure|temp|distance|mass|force|power|energy|time)")


def unit_of(column: str) -> str | None:
    """Unit string of a column from its name, "" for a dimensionless one, None if it looks physical but has no
    unit suffix (such a name breaks docs/contract.md §6)."""
    if column in CANONICAL_UNITS:
        return CANONICAL_UNITS[column]
    for suffix in _SUFFIXES_LONGEST_FIRST:
        if column.endswith(suffix):
            return SUFFIX_UNITS[suffix]
    if _PHYSICAL_WORDS.search(column):
        return None
    return ""
