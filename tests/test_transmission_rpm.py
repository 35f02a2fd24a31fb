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

import pytest

from fmtvproc import config
from fmtvproc.constants import NV_CONSTANT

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
