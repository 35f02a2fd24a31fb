"""The new user's workflow on an independent-truth campaign (``fmtvproc.synth.independent``), for the tests:
the analysis model from the configs, the campaign's road load as the coast-down stage gives it, the fuel map from
the bsfc stage and the shift schedule from the shifts stage run on the campaign's own decoded tables, each test
aligned on its cycle (``gap.from_decoded``), the converter stage's curve, then the gap stage."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pandas as pd

from fmtvproc import bsfc as B
from fmtvproc import gap as G
from fmtvproc import shifts as S
from fmtvproc.config import load_cycle, load_track
from fmtvproc.sim.model import load_sim_model
from fmtvproc.sim.params import idle_set_point_rpm
from fmtvproc.synth.independent import Campaign

MODEL = "fmtv_allison_baseline"


def analysis_params(c: Campaign, *, converter: bool = False):
    """The analysis model with the campaign's fitted road load, fuel map with the standing idle speed, and shift
    schedule with its timing; the converter: with ``converter`` the converter stage's curve (as the gap stage takes
    it where the stage ran), else the configs'."""
    sm = load_sim_model(MODEL)
    p = sm.params()
    rl = c.road_load
    p = p.with_(road_load_f0_n=rl["f0_n"], road_load_f1_n_per_kph=rl["f1_n_per_kph"],
                road_load_f2_mech_n_per_kph2=rl["f2_mech_n_per_kph2"],
                road_load_f2_aero_n_per_kph2=rl["f2_aero_n_per_kph2"])
    tables = [(t.test, t.table) for t in c.tests]
    _, _, fuel_map = B.analyse(tables)
    speed, torque, fuel, _ = B.map_grid(fuel_map)
    p = p.with_(fuel_speed_rpm=np.asarray(speed, float), fuel_torque_nm=np.asarray(torque, float),
                fuel_kgph=np.ascontiguousarray(fuel, float))
    idle = B.standing_idle(tables)
    if idle is not None:
        p = p.with_(idle_speed_rpm=idle_set_point_rpm(p, idle.speed_rpm, idle.torque_nm))
    n = p.gear_ratio.size
    events = [S.request_events(t.table, test_id=t.test, n_gears=n) for t in c.tests]
    sched = S.analyse(pd.concat(events, ignore_index=True), n_gears=n)
    up, down = S.schedule_arrays(sched.table, n)
    p = p.with_(up_kph=np.where(np.isfinite(up), up, p.up_kph), down_kph=np.where(np.isfinite(down), down,
                                                                                  p.down_kph))
    if sched.timing is not None:
        p = p.with_(shift_delay_s=sched.timing.delay_s, shift_duration_s=sched.timing.duration_s)
    if converter:
        p = fitted_converter(c).apply(p, sm.parts.transmission.name)
    return sm, p


def fitted_converter(c: Campaign):
    """The converter stage on the campaign (its drive-cycle tests and the coast-downs' neutral idle), read through
    the configs as the CLI reads it."""
    from fmtvproc import converter as C
    from fmtvproc.config import load_engine, load_transmission, load_vehicle
    from fmtvproc.sim.fitted import FittedConverter

    veh = load_vehicle("fmtv_m1078_a1r")
    box, eng = load_transmission(veh.transmission), load_engine(veh.engine)
    tc = box.torque_converter
    curve = C.ConfigCurve(np.asarray(tc.speed_ratio, float), np.asarray(tc.torque_ratio, float),
                          np.asarray(tc.capacity_factor_rpm_per_sqrt_nm, float))
    rl = c.road_load
    dl = C.Driveline.from_configs(veh, box, eng, (rl["f0_n"], rl["f1_n_per_kph"],
                                                 rl["f2_mech_n_per_kph2"] + rl["f2_aero_n_per_kph2"]))
    r = C.analyse([(t.test, t.table) for t in c.tests], [c.neutral_idle], dl, curve,
                  torque_step_nm=0.01 * eng.reference_torque_nm, config_lockup_kph=tc.lockup_speed_kph)
    cur = r.curve
    return FittedConverter(box.name, cur["sr"].to_numpy(float), cur["tr"].to_numpy(float),
                           cur["k_factor_rpm_per_sqrt_nm"].to_numpy(float), cur["covered"].to_numpy(bool))


def measured(c: Campaign) -> tuple[list, list[str]]:
    tests, notes = [], []
    for t in c.tests:
        m, n = G.from_decoded(t.table, t.test, load_cycle(t.cycle))
        tests.append(m)
        notes += n
    return tests, notes


def run_gap(c: Campaign, *, settings: G.GapSettings | None = None, converter: bool = True
            ) -> tuple[G.GapReport, list]:
    settings = settings or G.GapSettings()
    sm, p = analysis_params(c, converter=converter)
    tests, _ = measured(c)
    rep = G.analyse(p, tests, sm.driver, sm.time_step_s, sm.fuel.density_kg_per_l, load_track("apg_oval"),
                    settings)
    return rep, tests


#: background effects of the independent truck that the gap may rightly name in any campaign (synth.independent:
#: the fuel meter's lag, the oval's climb, the cut-off's threshold and delay, the lock-up speed of its own, and its
#: shifts, which drop the engine's released inertia instead of passing it to the output)
BACKGROUND = ("fuel_meter_lag", "grade", "overrun_fuel_cutoff", "tc_lockup", "shift_inertia")


def with_coastdown_off(c: Campaign, off: float) -> Campaign:
    """The campaign with a coast-down whose rolling resistance (f0, f1) is ``1 / (1 + off)`` of what the truck's
    coast-downs gave: the tests' road load is ``off`` above the one the analysis is given (another day's tyres,
    a coast-down misfit), a truth the analysis does not know."""
    rl = dict(c.road_load)
    rl["f0_n"] /= 1.0 + off
    rl["f1_n_per_kph"] /= 1.0 + off
    return replace(c, road_load=rl)


def outcome(seed: int, hidden: tuple[str, ...] = (), *, fault: bool = False, n_tests: int = 3,
            coastdown_off: float = 0.0) -> dict:
    """One independent campaign through the workflow: what was hidden and found, with intervals, the fuel gap
    before and after (model − measured, %), the road load's level, and the cycle alignment's errors;
    ``coastdown_off``: the coast-down's rolling resistance off by that share (``with_coastdown_off``)."""
    from fmtvproc.synth.independent import campaign

    c = campaign(seed, hidden, fault=fault, n_tests=n_tests)
    if coastdown_off:
        c = with_coastdown_off(c, coastdown_off)
    rep, tests = run_gap(c)
    before = rep.before.set_index("test")
    after = rep.after.set_index("test")
    return {
        "seed": seed, "hidden": hidden, "truth": c.hidden, "faulty_test": c.faulty_test,
        "truck": {"fuel_cutoff_min_rpm": c.truck.fuel_cutoff_min_rpm,
                  "fuel_cutoff_delay_s": c.truck.fuel_cutoff_delay_s, "lockup_kph_2nd": float(c.truck.lockup_kph[1])},
        "accepted": [(a.name, a.params, a.interval, a.shrink_pct) for a in rep.search.accepted],
        "gap_before_pct": before["fuel_gap_pct"].to_dict(), "gap_after_pct": after["fuel_gap_pct"].to_dict(),
        "align_error_s": [m.alignment.offset_s - (t.cycle_start_s + t.driver_reaction_s)
                          for m, t in zip(tests, c.tests, strict=True)],
        "unexplained": {k: v for k, v in rep.unexplained.items() if k != "shapes"},
        "anomalies": [a["test"] for a in rep.anomalies],
        "road_load_level": rep.road_load_level,
    }
