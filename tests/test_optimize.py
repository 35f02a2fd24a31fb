"""The §7.1 shift-schedule optimizer: bounds, order repair, the interpolated start, the search on a cost whose
optimum is known, and the real model (direction of the saving, two starts, convergence)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from fmtvproc import optimize as O
from fmtvproc.config import load_cycle, load_shift_schedule, order_problems
from fmtvproc.constants import NV_CONSTANT
from fmtvproc.sim.model import load_sim_model
from fmtvproc.sim.schedule import Schedule, ShiftPoint


@pytest.fixture(scope="module")
def allison():
    return load_sim_model("fmtv_allison_baseline")


@pytest.fixture(scope="module")
def params(allison):
    return allison.params()


def _schedule(name: str, n: int = 7) -> Schedule:
    s = load_shift_schedule(name)
    return Schedule.from_pairs(n, dict(s.up_kph), dict(s.down_kph))


def _rpm(p, gear, kph):
    """Independent formula: rpm = V [km/h] x 2652.58 x overall ratio / R_R [mm] (study §7.3)."""
    return kph * NV_CONSTANT * p.overall_ratio(gear) / (p.rolling_radius_m * 1000.0)


def test_schedule_points_labels_and_rpm(params):
    sched = _schedule("allison_experimental")
    assert [pt.label for pt in sched.points()] == ["u2-3", "u3-4", "u4-5", "u5-6", "u6-7",
                                                   "d3-2", "d4-3", "d5-4", "d6-5", "d7-6"]
    table = sched.table(params)
    row = table[table.event == "u5-6"].iloc[0]
    assert row.speed_kph == 33.67  # configs/shift_schedules/allison_experimental.toml
    assert row.engine_speed_from_rpm == pytest.approx(_rpm(params, 5, 33.67), rel=1e-12)
    assert row.engine_speed_to_rpm == pytest.approx(_rpm(params, 6, 33.67), rel=1e-12)


def test_point_bounds_follow_neighbours_gap_and_engine_speed(params):
    sched = _schedule("allison_experimental")
    s = O.OptimizerSettings()
    # up 4-5 lies between up 3-4 + gap and up 5-6 - gap, and above its own downshift 5-4 + gap
    lo, hi = O.point_bounds(ShiftPoint("up", 4), sched, params, s)
    assert lo == pytest.approx(max(22.46, 24.05) + s.min_gap_kph)
    assert hi == pytest.approx(min(33.67 - s.min_gap_kph, params.max_speed_rpm / (_rpm(params, 4, 1.0))))
    # down 3-2: no lower than 750 rpm in 3rd, below up 2-3 - gap and down 4-3 - gap
    lo, hi = O.point_bounds(ShiftPoint("down", 3), sched, params, s)
    assert lo == pytest.approx(750.0 / _rpm(params, 3, 1.0))
    assert hi == pytest.approx(min(11.05, 16.95) - s.min_gap_kph)


@given(st.lists(st.floats(2.0, 80.0), min_size=10, max_size=10))
def test_repair_orders_any_schedule_and_only_raises(values):
    """Property: whatever the speeds, the repaired schedule passes the config loader's order check, keeps every
    downshift at or above 750 rpm in the gear it leaves, and never lowers a point."""
    p = load_sim_model("fmtv_allison_baseline").params()
    s = O.OptimizerSettings()
    up, down = np.full(7, np.inf), np.full(7, -np.inf)
    up[1:6], down[2:7] = values[:5], values[5:]
    raw = Schedule(up, down, 2, 7)
    fixed = O.repair(raw, p, s)
    ups = {(g, g + 1): fixed.up_kph[g - 1] for g in range(2, 7)}
    downs = {(g + 1, g): fixed.down_kph[g] for g in range(2, 7)}
    assert order_problems(ups, downs) == []
    for g in range(3, 8):
        assert _rpm(p, g, fixed.down_kph[g - 1]) >= 750.0 - 1e-6
    assert np.all(fixed.up_kph[1:6] >= raw.up_kph[1:6]) and np.all(fixed.down_kph[2:7] >= raw.down_kph[2:7])


def test_interpolated_schedule_reproduces_its_source_and_holds_rpm_beyond_it(params):
    source = _schedule("allison_experimental")
    loose = O.OptimizerSettings(min_downshift_rpm=500.0, min_gap_kph=0.1)
    same = O.interpolated_schedule(params, source, params, (2, 7), loose)
    np.testing.assert_allclose(same.up_kph[1:6], source.up_kph[1:6], rtol=1e-12)
    np.testing.assert_allclose(same.down_kph[2:7], source.down_kph[2:7], rtol=1e-12)
    zf = load_sim_model("fmtv_zf_base_fd").params()
    start = O.interpolated_schedule(params, source, zf, (1, 12), loose)
    # ZF 1st (12.33 x 7.8) is lower than any Allison gear: held at the rpm of the Allison's up 2-3 in 2nd
    assert _rpm(zf, 1, start.up_kph[0]) == pytest.approx(_rpm(params, 2, 11.05), rel=1e-9)
    assert order_problems({(g, g + 1): start.up_kph[g - 1] for g in range(1, 12)},
                          {(g + 1, g): start.down_kph[g] for g in range(1, 12)}) == []


class BowlEvaluator:
    """A cost with a known optimum: cycle fuel 3000 g + Σ w (v - v*)² over the points, plus a coupling between
    up 3-4 and up 4-5 (the moves interact), and a truck that falls behind (distance 1 % short) when up 2-3 is
    below 11 km/h, where the unconstrained optimum lies."""

    TRUE_UP = {2: 10.5, 3: 20.0, 4: 27.0, 5: 35.0, 6: 50.0}
    TRUE_DOWN = {3: 10.0, 4: 15.0, 5: 22.0, 6: 30.0, 7: 42.0}

    def __init__(self, p, flat_down: int | None = None):
        self.p, self.runs, self.flat_down = p, 0, flat_down

    def fuel(self, s: Schedule) -> float:
        f = 3000.0
        for g, v in self.TRUE_UP.items():
            f += 0.8 * (s.up_kph[g - 1] - v) ** 2
        for g, v in self.TRUE_DOWN.items():
            f += (0.0 if g == self.flat_down else 0.5) * (s.down_kph[g - 1] - v) ** 2
        f += 0.3 * (s.up_kph[2] - 20.0) * (s.up_kph[3] - 27.0)
        return f

    def many(self, scheds):
        self.runs += len(scheds)
        return [(self.fuel(s), 11800.0 if s.up_kph[1] < 11.0 else 11920.0) for s in scheds]


def test_optimizer_finds_a_known_optimum_and_respects_feasibility(params):
    start = _schedule("allison_experimental")
    ev = BowlEvaluator(params)
    res = O.optimize(ev, start)
    assert res.converged and res.n_iterations <= 6
    fuels = res.iterations["fuel_g"].to_numpy()
    assert np.all(np.diff(fuels) <= 1e-9)  # every iteration saves fuel (or stops)
    # the converged point is within the convergence threshold of the optimum: each w (v - v*)^2 <= 1 g
    for g, v in BowlEvaluator.TRUE_UP.items():
        if g == 2:
            continue
        assert res.schedule.up_kph[g - 1] == pytest.approx(v, abs=math.sqrt(1.0 / 0.8) + 0.25), g
    for g, v in BowlEvaluator.TRUE_DOWN.items():
        # downshifts take the lowest speed within flat_tol (1 g) of their best: up to sqrt(1/0.5) below
        assert v - math.sqrt(1.0 / 0.5) - 0.25 <= res.schedule.down_kph[g - 1] <= v + 0.25, g
    # up 2-3 wants 10.5 km/h, where the truck falls behind: it stops at the feasible edge
    assert 11.0 <= res.schedule.up_kph[1] <= 11.25
    assert res.fuel_g < res.fuel_start_g


def test_a_flat_point_is_flagged_and_a_flat_downshift_takes_its_lowest_speed(params):
    res = O.optimize(BowlEvaluator(params, flat_down=7), _schedule("allison_experimental"))
    last = res.points.groupby("event", sort=False).tail(1).set_index("event")
    assert bool(last.loc["d7-6", "flat"])
    assert last.loc["d7-6", "best_kph"] == pytest.approx(last.loc["d7-6", "lo_kph"], abs=1e-3)
    assert not bool(last.loc["u3-4", "flat"])


def test_optimizer_settings_refuse_nonsense():
    from fmtvproc.errors import UsageError

    with pytest.raises(UsageError, match="step_kph"):
        O.OptimizerSettings(step_kph=0.0)
    with pytest.raises(UsageError, match="max_candidates"):
        O.OptimizerSettings(max_candidates=2)


@pytest.fixture(scope="module")
def two_starts(allison, params):
    cycle = load_cycle("ftp72")
    out = {}
    for name in ("allison_experimental", "allison_optimized"):
        ev = O.CycleFuel(params, cycle, allison.driver, allison.time_step_s, workers=2)
        out[name] = O.optimize(ev, _schedule(name))
    return out


def test_optimized_allison_uses_less_fuel_and_converges_in_a_handful(two_starts):
    """Study §7.1-7.2: the optimized schedule beats the experimental one (study 1.64 %; ours about 2.7 % with the
    configs' parameters, docs/variants.md) and converges in a few iterations (study: three)."""
    res = two_starts["allison_experimental"]
    assert res.converged and res.n_iterations <= 6
    assert 1.0 < 100.0 * (1.0 - res.fuel_g / res.fuel_start_g) < 5.0


def test_two_start_schedules_give_the_same_schedule_within_the_flatness(two_starts):
    """The experimental schedule (§4.4) and the study's own optimized one (Figure 37) as starts. The cost is flat
    (study Figure 35: 0.5-1.0 g over much of a point's range) and not convex (FTP-72 cruises at a few speeds, so a
    threshold just above or below a cruise changes the gear held there). Tolerances: the two fuels within 0.2 %
    (the study's 0.5 g per point over the 10 points, about 6 g; measured 3.2 g), and at least 8 of the 10 points
    within 2 km/h (8 grid steps). Measured: 8 within 1.5 km/h; u5-6 and d7-6 land 3.1 km/h apart, in two local
    optima 3 g apart (docs/variants.md)."""
    a, b = two_starts["allison_experimental"], two_starts["allison_optimized"]
    assert abs(a.fuel_g / b.fuel_g - 1.0) <= 0.002
    diffs = np.array([abs(a.schedule.speed(pt) - b.schedule.speed(pt)) for pt in a.schedule.points()])
    assert (diffs <= 2.0).sum() >= 8, diffs
