"""Every config loads, and each study table round-trips from our TOML to the value printed in the study.

Expected values are parsed from the study text itself (tests/study_text.py), so a typo in a TOML file fails here.
Tolerances: values entered as printed compare exactly (to 1e-9); converted values compare within the printed
rounding of the source column.
"""

from __future__ import annotations

import math

import pytest

from fmtvproc import config
from fmtvproc.constants import KPH_PER_MPH, NM_PER_LBFT, NV_CONSTANT

EXACT = 1e-9


@pytest.mark.parametrize("kind", config.KINDS)
def test_every_config_loads(kind):
    names = config.available(kind)
    assert names, f"no {kind} configs"
    for name in names:
        obj = config.load(kind, name)
        assert obj.path.stem == name


def test_every_value_has_a_source_or_an_assumption():
    for kind in config.KINDS[:-1]:  # cycles are data files with an attribution line
        for name in config.available(kind):
            obj = config.load(kind, name)
            assert obj.provenance, f"{kind}/{name} records no provenance"
            for key, origin in obj.provenance.items():
                assert origin.kind in ("source", "assumed") and len(origin.text) > 10, (kind, name, key)


def test_values_the_study_does_not_give_are_marked_assumed():
    v = config.load_vehicle("fmtv_m1078_a1r")
    e = config.load_engine("cat_c7")
    t = config.load_transmission("allison_3700sp")
    assumed = {
        "aero.frontal_area_m2": v, "aero.yaw_coefficients": v, "driveline.axle_efficiency": v,
        "calibration.reference_torque_nm": e, "friction.torque_nm": e, "calibration.idle_speed_rpm": e,
        "torque_converter.curve.torque_ratio": t, "shifting.shift_duration_s": t,
    }
    for key, obj in assumed.items():
        assert obj.provenance[key].kind == "assumed", key
    for key in ("mass.test_mass_kg", "road_load.f0_n", "driveline.rear_transfer_case_ratio"):
        assert v.provenance[key].kind == "source", key


def test_vehicle_matches_study(study):
    v = config.load_vehicle("fmtv_m1078_a1r")
    m = study.effective_mass_text()
    assert v.test_mass_kg == m["linear_mass_kg"]
    assert v.rotating_inertia_kgm2 == m["rotating_inertia_kgm2"]
    assert v.rolling_radius_m * 1000 == pytest.approx(m["rolling_radius_mm"], abs=EXACT)
    # study §5.2.2 prints 9099 kg, rounded to the kilogram: M + I/R^2 = 9098.86
    assert v.effective_mass_kg == pytest.approx(m["effective_mass_kg"], abs=0.5)
    rl = study.road_load_61()
    assert (v.road_load_f0_n, v.road_load_f1_n_per_kph, v.road_load_f2_n_per_kph2) == (rl["A"], rl["B"], rl["C"])
    fdr = study.fdr_text()
    assert v.transfer_case_ratio == fdr["transfer_case"] and v.rear_transfer_case_ratio == fdr["rear_tc"]
    assert v.axle_ratio_overall == pytest.approx(7.8, abs=EXACT)  # study §5.2.2 "overall ratio of 7.8:1"
    loads = study.axle_loads()
    by_rating = {a.rating.upper(): a for a in v.axle_loads}
    for rating in ("CLUB", "GR5E"):
        row, cfg = loads[rating], by_rating[rating]
        assert (cfg.front_kg, cfg.rear_kg, cfg.total_kg) == (row["front_kg"], row["rear_kg"], row["total_kg"])
        assert (cfg.dim_a_m * 1000, cfg.dim_b_m * 1000) == pytest.approx((row["A_mm"], row["B_mm"]), abs=1e-6)
    assert v.max_payload_kg == loads["max_payload_kg"]


def test_first_gear_nv_reproduces_study_251(study):
    """Study §7.3: first-gear N/V of the base Allison is 251 = 6.93 x 7.8 x 1.2 x 0.84 x 2652.58 / 574."""
    v = config.load_vehicle("fmtv_m1078_a1r")
    t = config.load_transmission("allison_3700sp")
    nv = NV_CONSTANT * v.overall_ratio(t.gear_ratio(1)) / (v.rolling_radius_m * 1000)
    assert nv == pytest.approx(study.fdr_text()["nv_first"]["Allison"], abs=1.0)  # printed as an integer (251.8)
    assert NV_CONSTANT == pytest.approx(study.fdr_text()["k"], abs=5e-5)  # printed to 4 decimals


def test_engine_matches_study(study):
    e = config.load_engine("cat_c7")
    spec = study.engine_spec()
    assert e.displacement_l == spec["displacement_l"] and e.inertia_kgm2 == spec["inertia_kgm2"]
    assert (e.idle_speed_min_rpm, e.idle_speed_max_rpm) == spec["idle_rpm"]
    assert e.max_speed_rpm == spec["max_rpm"]
    rows = study.wot_table()
    assert list(e.wot_speed_rpm) == [r[0] for r in rows]
    # the config stores lb-ft as printed and converts: compare back in lb-ft to float precision
    assert [t / NM_PER_LBFT for t in e.wot_torque_nm] == pytest.approx([r[2] for r in rows], abs=1e-9)
    # the printed power column follows from torque x speed within its 1 bhp rounding (checked by the loader too)
    for n, _, t in rows:
        assert t * n / 5252.113 == pytest.approx(dict((r[0], r[1]) for r in rows)[n], abs=0.5 + 0.002 * t * n / 5252)


@pytest.mark.parametrize("figure,name", [(5, "allison_3700sp"), (6, "zf_astronic_12_fig6"),
                                         (7, "eaton_ultrashift_plus_10")])
def test_gear_tables_match_study(study, figure, name):
    t = config.load_transmission(name)
    rows = study.gear_table(figure)
    assert list(t.labels) == [r["label"] for r in rows]
    assert list(t.ratio) == [r["ratio"] for r in rows]
    assert list(t.inertia_kgm2) == [r["inertia_kgm2"] for r in rows]
    assert list(t.efficiency) == [r["efficiency"] for r in rows]
    # the printed step column is ratio[g-1]/ratio[g] rounded to 3 decimals: our ratios must reproduce it
    for step, row in zip(t.ratio_steps(), rows[1:], strict=True):
        assert step == pytest.approx(row["step"], abs=0.0005 + 1e-9), row


def test_allison_torque_converter_and_sequence(study):
    t = config.load_transmission("allison_3700sp")
    assert t.torque_converter.stall_torque_ratio == 1.98  # study §3.1 "stall ratio of 1.98"
    assert t.torque_converter.torque_ratio_at(0.0) == pytest.approx(1.98, abs=EXACT)
    assert [(s.gear, s.lockup, s.optional) for s in t.sequence] == [
        (1, False, False), (1, True, True), (2, False, False), (2, True, False), (3, True, False),
        (4, True, False), (5, True, False), (6, True, False), (7, True, False)]
    assert t.skipped_gears == (1,)


def _schedule_speeds(schedule):
    return ({k: v for k, v in schedule.up_kph.items()}, {k: v for k, v in schedule.down_kph.items()})


def test_allison_experimental_default_is_the_swapped_table(study):
    printed = study.allison_experimental_schedule(1)
    assert printed == study.allison_experimental_schedule(2)  # §4.4 and Figure 28 print the same table
    default = config.load_shift_schedule("allison_experimental")
    up, down = _schedule_speeds(default)
    assert down == printed["down"]
    swapped = dict(printed["up"])
    swapped[(3, 4)], swapped[(4, 5)] = printed["up"][(4, 5)], printed["up"][(3, 4)]
    assert up == swapped
    as_printed = config.load_shift_schedule("allison_experimental", as_printed=True)
    assert _schedule_speeds(as_printed) == (printed["up"], printed["down"])
    assert config.order_problems(printed["up"], printed["down"])  # the printed table really fails the check
    assert default.launch_gear == 2  # 1st skipped (study §3.1, §6.2)


@pytest.mark.parametrize("figure,name", [(37, "allison_optimized"), (39, "zf_base_fd"), (41, "eaton_base_fd"),
                                         (48, "zf_revised_fd"), (50, "eaton_revised_fd")])
def test_optimized_schedules_match_study(study, figure, name):
    table = study.optimized_schedule(figure)
    s = config.load_shift_schedule(name)
    up, down = _schedule_speeds(s)
    assert up == {k: v[0] for k, v in table["up"].items()}
    assert down == {k: v[0] for k, v in table["down"].items()}


def test_skipped_gears_at_base_final_drive():
    """Study §7.1: at the base final drive the ZF skips gears 1-4 and the Eaton gears 1-3."""
    assert config.load_shift_schedule("zf_base_fd").launch_gear == 5
    assert config.load_shift_schedule("eaton_base_fd").launch_gear == 4
    assert config.load_shift_schedule("zf_revised_fd").launch_gear == 1


def test_fuel_density_reproduces_both_study_conversions(study):
    """DF2 density 0.8486 kg/L: both §6.4 conversions round to the printed mi/gal over the FTP-72 distance;
    0.85 kg/L does not (it gives 6.30 and 6.11)."""
    fuel = config.load_fuel("df2")
    cycle = config.load_cycle("ftp72")
    f = study.fuel_figures()
    for grams, mpg in ((f["exp_g"], f["exp_mpg"]), (f["model_g"], f["model_mpg"])):
        assert round(fuel.mpg(grams, cycle.distance_km), 2) == mpg
    other = config.Fuel(name="x", description="x", density_kg_per_l=0.85, lower_heating_value_mj_per_kg=42.8,
                        provenance={}, path=fuel.path)
    assert round(other.mpg(f["exp_g"], cycle.distance_km), 2) != f["exp_mpg"]
    assert round(other.mpg(f["model_g"], cycle.distance_km), 2) != f["model_mpg"]


def test_cycles_match_published_figures():
    """shared/data/README.md: FTP-72 1370 points, 11.99 km (7.45 mi), max 91.2 km/h; HWFET 766 points,
    16.51 km; US06 601 points, 12.89 km. Distances to their printed 0.01 km; max speed to 0.1 mph rounding."""
    expect = {"ftp72": (1370, 11.99, 91.2), "hwfet": (766, 16.51, 96.4), "us06": (601, 12.89, 129.2)}
    for name, (points, km, vmax) in expect.items():
        c = config.load_cycle(name)
        assert c.time_s.size == points
        assert c.distance_km == pytest.approx(km, abs=0.005)
        assert c.speed_kph.max() == pytest.approx(vmax, abs=0.05 * KPH_PER_MPH + 0.05)
        assert not c.speed_kph.flags.writeable


def test_track_profile_follows_section_4_5():
    """Study §4.5: 1.6 km level straights, half-circle curves of 0.8 km radius at a 1:42 slope, down D->A."""
    t = config.load_track("apg_oval")
    assert t.lap_length_m == pytest.approx(2 * 1600 + 2 * math.pi * 800, abs=1e-6)
    p = t.point_distance_m
    mid_bc, mid_da = (p["B"] + p["C"]) / 2, (p["D"] + t.lap_length_m) / 2
    assert t.grade_pct([800.0, mid_bc, (p["C"] + p["D"]) / 2, mid_da]) == pytest.approx([0, 100 / 42, 0, -100 / 42])
    assert t.elevation_m(p["C"]) == pytest.approx(math.pi * 800 / 42)  # the ~60 m climb flagged 'verify'
    assert t.elevation_m(t.lap_length_m + 10.0) == pytest.approx(t.elevation_m(10.0))  # laps wrap
    assert "verify against survey" in t.verify
