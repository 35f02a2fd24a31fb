"""The transmission configs reproduce the rpm columns of study Figures 39, 41, 48 and 50 from the speed columns.

rpm = V [km/h] × 2652.5824 × gear × 1.2 × 0.84 × axle / R_R [mm] (study §7.3), in the gear shifted out of.
Which configuration does it (the finding recorded in docs/transmission_ratios.md):
  Fig 39: zf_astronic_12_implied at axle 7.8     Fig 41: eaton_ultrashift_plus_10 (Figure 7) at axle 7.8
  Fig 48: zf_astronic_12_implied at axle 3.766   Fig 50: eaton_ultrashift_plus_10 at axle 3.766
Figure 6's printed ZF ratios do not (checked below), nor does the 4.50 axle the text of §7.3 names.
Tolerance per row: the printed rounding of speed (half a unit of its last decimal, relative), of the gear ratio
(half a unit of its 3rd decimal, relative) and of rpm (half a unit of its last decimal).
"""

from __future__ import annotations

import re

import pytest

from fmtvproc import config
from fmtvproc.config.shift_schedule import printed_rpm_errors
from fmtvproc.constants import NV_CONSTANT
from fmtvproc.errors import ConfigError

CASES = [(39, "zf_base_fd", 7.8), (41, "eaton_base_fd", 7.8), (48, "zf_revised_fd", 3.766),
         (50, "eaton_revised_fd", 3.766)]


def _rows(study, figure):
    table = study.optimized_schedule(figure)
    for kind in ("up", "down"):
        for (a, b), (kph, rpm) in table[kind].items():
            yield (a, b), kph, rpm, table["decimals"][(kind, a, b)]


def _predicted_rpm(vehicle, transmission, gear, kph, axle):
    return kph * NV_CONSTANT * vehicle.overall_ratio(transmission.gear_ratio(gear), axle) / (
        vehicle.rolling_radius_m * 1000)


@pytest.mark.parametrize("figure,schedule_name,axle", CASES)
def test_rpm_columns_reproduced(study, figure, schedule_name, axle):
    vehicle = config.load_vehicle("fmtv_m1078_a1r")
    schedule = config.load_shift_schedule(schedule_name)
    transmission = config.load_transmission(schedule.transmission)
    rpm_axle = schedule.rpm_column_axle_ratio_overall or schedule.axle_ratio_overall
    assert rpm_axle == axle
    rows = list(_rows(study, figure))
    assert rows
    for (a, _b), kph, rpm, (kph_dec, rpm_dec) in rows:
        ratio = transmission.gear_ratio(a)
        predicted = _predicted_rpm(vehicle, transmission, a, kph, rpm_axle)
        rel = 0.5 * 10.0**-kph_dec / kph + 0.0005 / ratio
        assert predicted == pytest.approx(rpm, abs=rpm * rel + 0.5 * 10.0**-rpm_dec), (figure, a, _b, kph)


def test_figure_6_ratios_and_the_stated_axle_do_not_reproduce_them(study):
    """The negative: Figure 6's ZF ratios miss Figure 39 by far more than rounding, and 4.50 misses Figure 48."""
    vehicle = config.load_vehicle("fmtv_m1078_a1r")
    fig6 = config.load_transmission("zf_astronic_12_fig6")
    implied = config.load_transmission("zf_astronic_12_implied")
    (a, _), kph, rpm, _ = next(_rows(study, 39))
    assert abs(_predicted_rpm(vehicle, fig6, a, kph, 7.8) / rpm - 1) > 0.05
    (a, _), kph, rpm, _ = next(_rows(study, 48))
    assert abs(_predicted_rpm(vehicle, implied, a, kph, 4.50) / rpm - 1) > 0.10


# -- the printed rpm columns carried by the schedule configs ([printed_rpm.up] / [printed_rpm.down]) -------------

def _toml_literal(path, table, key):
    """The value of `key` in [table] exactly as written in the TOML text (to compare printed digits)."""
    text = path.read_text(encoding="utf-8")
    body = text.split(f"[{table}]\n", 1)[1].split("\n[", 1)[0]
    return re.search(rf'^"{re.escape(key)}" = (\S+)$', body, re.MULTILINE).group(1)


@pytest.mark.parametrize("figure,schedule_name,axle", CASES)
def test_printed_rpm_tables_match_study(study, figure, schedule_name, axle):
    table = study.optimized_schedule(figure)
    schedule = config.load_shift_schedule(schedule_name)
    for kind, loaded in (("up", schedule.printed_up_rpm), ("down", schedule.printed_down_rpm)):
        assert dict(loaded) == {pair: rpm for pair, (_kph, rpm) in table[kind].items()}, (figure, kind)
        section = "7.1" if figure in (39, 41) else "7.3"
        for a, b in loaded:  # digit for digit: the same number of decimals as printed, and the source named
            literal = _toml_literal(schedule.path, f"printed_rpm.{kind}", f"{a}-{b}")
            assert len(literal.partition(".")[2]) == table["decimals"][(kind, a, b)][1], (figure, kind, a, b)
            origin = schedule.provenance[f"printed_rpm.{kind}.{a}-{b}"]
            assert origin.text == f"study §{section} Figure {figure} rpm column, as printed"


def test_schedule_without_printed_rpm_has_empty_tables():
    schedule = config.load_shift_schedule("allison_experimental")
    assert dict(schedule.printed_up_rpm) == {} and dict(schedule.printed_down_rpm) == {}
    assert printed_rpm_errors(schedule, config.load_transmission("allison_3700sp"),
                              config.load_vehicle("fmtv_m1078_a1r"), 7.8) == []


def _max_error_pct(schedule, transmission_name, axle):
    rows = printed_rpm_errors(schedule, config.load_transmission(transmission_name),
                              config.load_vehicle("fmtv_m1078_a1r"), axle)
    assert len(rows) == len(schedule.printed_up_rpm) + len(schedule.printed_down_rpm) > 0
    return max(abs(row["error_pct"]) for row in rows)


@pytest.mark.parametrize("figure,schedule_name,axle", CASES)
def test_printed_rpm_errors_single_out_the_documented_reading(figure, schedule_name, axle):
    """docs/transmission_ratios.md's reading reproduces every printed rpm; Figure 6's ZF ratios and 4.50 do not."""
    schedule = config.load_shift_schedule(schedule_name)
    assert _max_error_pct(schedule, schedule.transmission, axle) < 0.1
    assert _max_error_pct(schedule, schedule.transmission, 4.50) > 5
    if schedule.transmission == "zf_astronic_12_implied":
        assert _max_error_pct(schedule, "zf_astronic_12_fig6", axle) > 5


def test_printed_rpm_errors_row():
    """One row by hand: Figure 39 u5-6 at 8.5895 km/h, 1424.691 rpm, read in 5th (the gear shifted out of)."""
    schedule = config.load_shift_schedule("zf_base_fd")
    vehicle = config.load_vehicle("fmtv_m1078_a1r")
    transmission = config.load_transmission("zf_astronic_12_implied")
    row = printed_rpm_errors(schedule, transmission, vehicle, 7.8)[0]
    expected = _predicted_rpm(vehicle, transmission, 5, 8.5895, 7.8)
    assert row == {"direction": "up", "from_gear": 5, "to_gear": 6, "speed_kph": 8.5895, "printed_rpm": 1424.691,
                   "predicted_rpm": pytest.approx(expected),
                   "error_pct": pytest.approx(100 * (expected / 1424.691 - 1))}
    down = [r for r in printed_rpm_errors(schedule, transmission, vehicle, 7.8) if r["direction"] == "down"][0]
    assert (down["from_gear"], down["to_gear"], down["printed_rpm"]) == (6, 5, 780.254)
    assert down["predicted_rpm"] == pytest.approx(_predicted_rpm(vehicle, transmission, 6, 6.09726, 7.8))


def test_printed_rpm_pair_not_in_speed_tables_is_refused(tmp_path):
    source = config.configs_root() / "shift_schedules" / "eaton_base_fd.toml"
    text = source.read_text(encoding="utf-8")
    edited = text.replace('"10-9" = 1146.968', '"10-9" = 1146.968\n"11-10" = 1200.000')
    assert edited != text
    path = tmp_path / "eaton_base_fd.toml"
    path.write_text(edited, encoding="utf-8")
    with pytest.raises(ConfigError) as info:
        config.load_shift_schedule(path)
    err = info.value
    assert err.key == "printed_rpm.down.11-10"
    assert "11-10" in err.message() and str(path) in err.message()
    assert path.read_text().splitlines()[err.line - 1].startswith('"11-10"')


def test_printed_rpm_unknown_key_is_refused(tmp_path):
    source = config.configs_root() / "shift_schedules" / "zf_base_fd.toml"
    path = tmp_path / "zf_base_fd.toml"
    path.write_text(source.read_text(encoding="utf-8").replace("[printed_rpm.down]", "[printed_rpm.dwn]"),
                    encoding="utf-8")
    with pytest.raises(ConfigError) as info:
        config.load_shift_schedule(path)
    assert info.value.key == "printed_rpm.dwn" and "unknown key" in info.value.message()
