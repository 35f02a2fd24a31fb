"""The gap workflow on campaigns of the independent truth truck (issue 18): a truck whose physics differ in form
from the analysis model (``fmtvproc.synth.truck``), through the user's workflow (``tests/workflow.py``: the fuel
map with the standing idle and the shift schedule with its timing from the bsfc and shifts stages on the
campaign's own tables, the coast-down's road load, each test aligned on its cycle, then the gap).

Seeds 200-229 are the acceptance seeds; the thresholds were set on seeds 1-6 and never on these. CI
(FMTVPROC_SLOW=1) runs seed 200 of every scenario (11 campaigns, about 1 minute on 2 cores) and the controls of
seeds 200-203 with the coast-down off (8 campaigns);
FMTVPROC_SLOW=independent runs seeds 200-204, FMTVPROC_SLOW=full all 30 (about 35 minutes), FMTVPROC_SLOW=205-214
a range of them; FMTVPROC_INDEPENDENT_CSV=path writes the per-campaign rows (docs/acceptance/ keeps those
measured). docs/gap.md has the tables. The floors sit under issue 18's targets where the workflow does not
reach them yet: the named share (80 %, issue 18 asks 90 %), the outside effect's clean share (80 %) and the
torque effects' interval coverage (60 % pooled, 85 % asked), the remaining fuel gap (1 % pooled over the
campaigns, 2.5 % in any one not reported as unexplained, 3.5 % in any; issue 18 asks 1 % in each, docs/gap.md:
what is open) and the controls' clean share with the coast-down off (75 %, 95 % asked)."""

from __future__ import annotations

import math
import os
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pandas as pd
import pytest
import workflow as W


def _seeds(spec: str) -> range:
    """The acceptance seeds FMTVPROC_SLOW asks: "full" 200-229, "independent" 200-204, "A-B" seeds A to B (a
    share of the 30, for a run split over sessions), anything else seed 200."""
    if spec in ("full", "independent"):
        return {"full": range(200, 230), "independent": range(200, 205)}[spec]
    lo, sep, hi = spec.partition("-")
    if sep and lo.isdigit() and hi.isdigit() and 200 <= int(lo) <= int(hi) <= 229:
        return range(int(lo), int(hi) + 1)
    return range(200, 201)


SEEDS = _seeds(os.environ.get("FMTVPROC_SLOW", ""))
#: where the per-campaign rows are written as CSV, if set (docs/acceptance/ keeps the measured ones)
ROWS_CSV = os.environ.get("FMTVPROC_INDEPENDENT_CSV", "")
SLOW = pytest.mark.skipif(not os.environ.get("FMTVPROC_SLOW"),
                          reason="gap on independent-truth campaigns: set FMTVPROC_SLOW=1 (seed 200 of each "
                          "scenario), independent (5 seeds), full (30) or A-B (seeds A to B of 200-229)")
#: scenario -> (hidden effects, a faulty test)
SCENARIOS = {
    "control": ((), False), "accessory": (("accessory",), False), "payload": (("payload",), False),
    "overrun_fuel_cutoff": (("overrun_fuel_cutoff",), False), "speed_limiter": (("speed_limiter",), False),
    "head_wind": (("head_wind",), False), "rr_warmup": (("rr_warmup",), False), "tc_lockup": (("tc_lockup",), False),
    "accessory+payload": (("accessory", "payload"), False), "outside": (("engine_speed_loss",), False),
    "fault": ((), True),
}


def _job(job):
    name, seed = job
    hidden, fault = SCENARIOS[name]
    return name, W.outcome(seed, hidden, fault=fault)


def _covers(effect: str, found: tuple, truth: dict) -> bool | None:
    """Whether an accepted effect's interval covers its truth (None: no interval on a truth parameter)."""
    _, params, interval, _ = found
    if effect == "overrun_fuel_cutoff":  # the truck never cuts: the threshold found must be "never"
        return not math.isfinite(params["min_rpm"])
    for key, (lo, hi) in interval.items():
        if key in truth:
            return lo <= truth[key] <= hi
    return None


@pytest.fixture(scope="module")
def independent(show):
    jobs = [(name, seed) for name in SCENARIOS for seed in SEEDS]
    with ProcessPoolExecutor(2) as pool:
        results = list(pool.map(_job, jobs))
    rows = []
    for name, r in results:
        acc = {a[0]: a for a in r["accepted"]}
        hidden = [h for h in r["hidden"] if h in acc or h != "engine_speed_loss"]
        named = [h for h in hidden if h in acc and h != "engine_speed_loss"]
        other = sorted(set(acc) - set(W.BACKGROUND) - set(r["hidden"]))
        cover = [_covers(h, acc[h], r["truth"][h]) for h in named]
        gaps = [abs(v) for t, v in r["gap_after_pct"].items() if t != r["faulty_test"]]
        rows.append({"scenario": name, "seed": r["seed"], "named_all": all(h in acc for h in r["hidden"]
                                                                           if h != "engine_speed_loss"),
                     "other_names": ",".join(other), "covered": sum(c is True for c in cover),
                     "intervals": sum(c is not None for c in cover),
                     "gap_before_pct": float(np.mean([abs(v) for v in r["gap_before_pct"].values()])),
                     "gap_after_pct": float(np.mean(gaps)),
                     "align_max_s": float(np.max(np.abs(r["align_error_s"]))),
                     "unexplained": r["unexplained"]["signature"] if r["unexplained"]["unexplained"] else "",
                     "localized": r["anomalies"] == ([r["faulty_test"]] if r["faulty_test"] else [])})
    table = pd.DataFrame(rows)
    if ROWS_CSV:
        table.to_csv(ROWS_CSV, index=False)
    summary = table.groupby("scenario", sort=False).agg(
        campaigns=("seed", "size"), named=("named_all", "sum"), other=("other_names", lambda x: int((x != "").sum())),
        covered=("covered", "sum"), intervals=("intervals", "sum"), gap_before=("gap_before_pct", "mean"),
        gap_after=("gap_after_pct", "mean"), gap_after_max=("gap_after_pct", "max"), align=("align_max_s", "max"),
        unexplained=("unexplained", lambda x: int((x != "").sum())), localized=("localized", "sum"))
    show(f"\ngap on independent-truth campaigns, seeds {SEEDS.start}-{SEEDS.stop - 1} (named: every hidden effect "
         "accepted; other: a name neither hidden nor background; covered: intervals on the truth; gap: mean |model "
         "- measured| fuel per test, %, the faulty test left out; unexplained: campaigns whose remaining gap is "
         "reported as unexplained; localized: the faulty test flagged and no other):\n"
         f"{summary.round(2).to_string()}")
    show("gap after per campaign, %: " + "; ".join(
        f"{name} {' '.join(f'{g:.2f}' for g in grp.gap_after_pct)}" for name, grp in table.groupby("scenario",
                                                                                                     sort=False)))
    odd = table[table["other_names"] != ""]
    if len(odd):
        show("other names: " + "; ".join(f"{r.scenario} seed {r.seed}: {r.other_names}" for r in odd.itertuples()))
    return table


@SLOW
@pytest.mark.slow
def test_single_hidden_effects_that_the_workflow_names(independent):
    """Accessory, payload, a truck that never cuts fuel, a speed limiter: each named in at least 80 % of its
    campaigns (issue 18 asks 90 %; docs/gap.md has the full table)."""
    t = independent
    for name in ("accessory", "payload", "overrun_fuel_cutoff", "speed_limiter"):
        rows = t[t.scenario == name]
        assert rows.named_all.mean() >= 0.8, (name, rows.named_all.tolist())


@SLOW
@pytest.mark.slow
def test_controls_get_no_hidden_effect_name(independent):
    """Nothing hidden beyond the differences every truck has: no name beyond the background in at least 80 % of
    the control campaigns (issue 18 asks 95 %; seeds 200-204: 5 of 5)."""
    rows = independent[independent.scenario == "control"]
    assert (rows.other_names == "").mean() >= 0.8, rows.other_names.tolist()


@SLOW
@pytest.mark.slow
def test_two_competing_torque_effects_are_named_together(independent):
    """Accessory 2-8 kW and payload 500-3000 kg hidden together: both named in at least 80 % (each used to soak
    up the other's signature when screened one at a time)."""
    rows = independent[independent.scenario == "accessory+payload"]
    assert rows.named_all.mean() >= 0.8, rows.named_all.tolist()


@SLOW
@pytest.mark.slow
def test_cold_tyres_are_named_and_their_mean_rise_covered(independent):
    """Tyres 20-50 % harder to roll when cold, decaying as 1/(1 + x/d) over the distance driven (the model's law
    is exp(-x/d)): named in at least 80 % of the campaigns, and the 95 % interval of their mean rise over the
    first 10 km covers the truck's in at least 60 % of them (seeds 200-204: named 5 of 5, covered 4 of 5; before
    the emulator's warm-up was put on the distance driven and the distance constant chosen with the set, 2 of 5
    and 0 of 2)."""
    rows = independent[independent.scenario == "rr_warmup"]
    assert rows.named_all.mean() >= 0.8, rows.named_all.tolist()
    assert rows.covered.sum() >= 0.6 * len(rows), rows.covered.tolist()


@SLOW
@pytest.mark.slow
def test_torque_effects_intervals_cover_their_truth(independent):
    """The accepted torque effects' 95 % intervals (accessory, payload, head wind, the pair), with the model-form
    term (docs/gap.md), cover their truth in at least 60 % of the intervals given, pooled over the scenarios
    (issue 18 asks 85 % per effect; seeds 200-204: 24 of 25, and 24 of 27 with cold tyres'; seed 200 alone: 4 of
    5, one of them with its truth 1 % inside its end, hence the floor under the measured share). Before that
    term: 7 of 25."""
    rows = independent[independent.scenario.isin(["accessory", "payload", "head_wind", "accessory+payload"])]
    assert rows.intervals.sum() >= len(rows)
    assert rows.covered.sum() >= 0.6 * rows.intervals.sum(), (rows.covered.tolist(), rows.intervals.tolist())


@SLOW
@pytest.mark.slow
def test_every_campaign_is_aligned_within_half_a_second(independent):
    assert independent.align_max_s.max() <= 0.5


@SLOW
@pytest.mark.slow
def test_an_effect_outside_the_library_gets_no_false_name_and_is_reported(independent):
    """An engine loss growing with engine speed squared (no candidate has it): no name beyond the background in at
    least 80 % of the campaigns (issue 18 asks 90 %), and its remaining gap reported as unexplained with an
    engine-speed-like signature in at least 80 %."""
    rows = independent[independent.scenario == "outside"]
    assert (rows.other_names == "").mean() >= 0.8, rows.other_names.tolist()
    assert (rows.unexplained == "engine-speed-like").mean() >= 0.8, rows.unexplained.tolist()


@SLOW
@pytest.mark.slow
def test_a_faulty_test_is_localized_and_no_sound_test_is_flagged(independent):
    """One test of three drags a brake (250-600 N): flagged as a test-specific anomaly, alone, in at least 90 %
    (issue 18's figure), and no test of the other campaigns is flagged in at least 90 % of them."""
    fault = independent[independent.scenario == "fault"]
    assert fault.localized.mean() >= 0.9, fault.localized.tolist()
    sound = independent[independent.scenario != "fault"]
    assert sound.localized.mean() >= 0.9, sound[~sound.localized][["scenario", "seed"]].values.tolist()


@SLOW
@pytest.mark.slow
def test_the_fuel_gap_left_is_about_one_percent(independent):
    """Issue 18: the mean |model - measured| fuel per test after the workflow at most 1 % per campaign (the faulty
    test left out; the effect outside the library is reported as unexplained instead). Asked of the pooled
    campaigns of every scenario the library can name, at most 1 %, and of each campaign at most 2.5 % unless it
    is reported as unexplained, and 3.5 % in any (seeds 200-204 when written: pooled 0.63 %, scenario means
    0.43-0.85 %, the worst campaign 2.15 %, a lock-up campaign: the driveline's own efficiency and mass, which no
    candidate carries, docs/gap.md; all 30 seeds on 2026-12-25: pooled 0.51 %, the worst 2.99 %, seed 227's
    19.7 km/h head wind named at 27 km/h, its force-like remainder reported)."""
    rows = independent[independent.scenario != "outside"]
    assert rows.gap_after_pct.mean() <= 1.0, rows.groupby("scenario").gap_after_pct.mean().round(2).to_dict()
    silent = rows[rows.unexplained == ""]
    assert silent.gap_after_pct.max() <= 2.5, silent.sort_values("gap_after_pct").tail(3)[["scenario", "seed",
                                                                                              "gap_after_pct"]]
    assert rows.gap_after_pct.max() <= 3.5, rows.sort_values("gap_after_pct").tail(3)[["scenario", "seed",
                                                                                          "gap_after_pct"]]


#: the coast-down's rolling resistance off by these shares (``workflow.with_coastdown_off``), on these seeds (four
#: in CI's run: a share needs more than one seed's two campaigns)
COASTDOWN_OFF = (0.04, -0.03)
COASTDOWN_SEEDS = SEEDS if len(SEEDS) > 1 else range(200, 204)


def _off_job(job):
    seed, off = job
    return seed, off, W.outcome(seed, coastdown_off=off)


@pytest.fixture(scope="module")
def coastdown_off(show):
    jobs = [(seed, off) for seed in COASTDOWN_SEEDS for off in COASTDOWN_OFF]
    with ProcessPoolExecutor(2) as pool:
        results = list(pool.map(_off_job, jobs))
    rows = [{"seed": seed, "off_pct": 100.0 * off, "level_pct": r["road_load_level"]["level_pct"],
             "se_pct": r["road_load_level"]["se_pct"], "applied": r["road_load_level"]["applied"],
             "other_names": ",".join(sorted({a[0] for a in r["accepted"]} - set(W.BACKGROUND))),
             "gap_after_pct": float(np.mean([abs(v) for v in r["gap_after_pct"].values()]))}
            for seed, off, r in results]
    table = pd.DataFrame(rows)
    show("\ncontrols with the coast-down's rolling resistance off (the road load's level, %, its SE, names beyond "
         f"the background, the fuel gap after):\n{table.round(3).to_string(index=False)}")
    return table


@SLOW
@pytest.mark.slow
def test_a_coastdown_off_by_a_few_percent_is_the_road_loads_level_and_no_effects_name(coastdown_off):
    """Control campaigns whose coast-down understates the tests' rolling resistance by 4 % or overstates it by 3 %
    (the truck's physics unchanged, ``workflow.with_coastdown_off``): the road load's level moves by what was
    planted, and no effect is named for it in most. The truck's own level against the model (its tyres'
    temperature law, their day-to-day spread: −4…+1 % on these seeds) is unknown and the same in both, so the
    truth is the ratio (1 + level₊₄) / (1 + level₋₃) = 1.04 / 0.97; asked within 1 % of it where neither campaign
    names anything (tuning seeds 1, 3, 4, 5: within 0.16-0.61 %; both levels are read from the same tests, so
    their SE of 0.2-0.5 % each mostly cancels, and what is left is the background effects' refits, which differ
    between the two). Names: a coast-down off by more than the stated 3 % (``rolling_level_uncertainty``) beside
    the truck's own level can be taken for a small tail wind, payload or accessory (tuning seeds 1-5: 8 of 10
    campaigns clean, seed 2 naming 115-130 kg with 0.6 kW or a 2.9 km/h tail wind; 7 of 10 before the level's
    stated uncertainty); asked: clean in at least 75 % (issue 18 asks 95 % of the controls)."""
    t = coastdown_off
    clean = t.other_names == ""
    assert clean.mean() >= 0.75, t[~clean][["seed", "off_pct", "other_names"]].values.tolist()
    pairs = t[t.groupby("seed").other_names.transform(lambda x: (x == "").all())]
    assert pairs.seed.nunique() >= len(COASTDOWN_SEEDS) / 2, t
    for seed, grp in pairs.groupby("seed"):
        level = grp.set_index("off_pct")["level_pct"]
        ratio = (1.0 + level[4.0] / 100.0) / (1.0 + level[-3.0] / 100.0)
        assert ratio == pytest.approx(1.04 / 0.97, abs=0.01), (seed, level.to_dict())
    assert t.gap_after_pct.max() <= 2.5, t
