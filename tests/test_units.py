"""Units follow from names (docs/contract.md §4, §6)."""

import pytest

from fmtvproc.units import CANONICAL_UNITS, unit_of


@pytest.mark.parametrize("name,unit", [
    ("time_s", "s"), ("engine_torque_nm", "N*m"), ("wheel_force_n", "N"), ("fuel_cum_g", "g"),
    ("bsfc_gpkwh", "g/kWh"), ("economy_mpg", "mi/gal"), ("inertia_kgm2", "kg*m2"), ("distance_km", "km"),
    ("coolant_temp_c", "degC"), ("gear_current", ""), ("gear_ratio_actual", ""), ("run_count", ""),
])
def test_unit_of(name, unit):
    assert unit_of(name) == unit


def test_physical_name_without_suffix_has_no_unit():
    assert unit_of("vehicle_speed") is None and unit_of("brake_torque") is None


def test_canonical_units_agree_with_suffix_rule():
    for name, unit in CANONICAL_UNITS.items():
        if unit:
            assert unit_of(name) == unit
