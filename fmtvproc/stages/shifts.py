"""The shift-schedule stage (study §4.4): the requested shifts per gear pair of a campaign's drive-cycle tests, the
schedule with its order check and load dependence, the shift timing, and the gear the model shifts to on it
(study Figure 29). Moved out of ``fmtvproc shifts`` (issue 20): the command finds the files and the folder and
prints what :func:`run_shifts` returns."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from fmtvproc import artifacts
from fmtvproc.config import load_transmission, load_vehicle
from fmtvproc.errors import FmtvprocError, NoResultError, UsageError
from fmtvproc.paths import campaign_paths
from fmtvproc.shifts import ShiftAnalysis, analyse, gear_agreement, request_events, schedule_arrays
from fmtvproc.stages.common import FileErrors, Warn, analysis_model, ignore, one_campaign, stage_inputs

UNITS = {"slope_tq_kph_per_pct": "km/h/%", "slope_app_kph_per_pct": "km/h/%"}
#: the test the measured and simulated gears are compared on (study Figure 29), else the first test
COMPARED_TEST = "021909_0003"


@dataclass(frozen=True)
class ShiftTests:
    """What :func:`read_tests` found: each test's requested shifts, its file and table, and the gearbox."""

    events: list  # pandas.DataFrame per test
    used: list[Path]
    tables: list  # artifacts.Artifact per test
    transmission: object  # config.Transmission

    @property
    def configs(self) -> list[dict]:
        return [t.config for t in self.tables]


@dataclass(frozen=True)
class ShiftsStage:
    result: ShiftAnalysis
    tests: ShiftTests
    compared_test: str  # the test of the gear comparison
    gear_agreement: float  # share of its moving samples where the model's gear is the truck's
    written: dict  # artifact name -> path


def read_tests(files: list[Path], *, tests: list[str] | None = None, transmission: str | None = None,
               warn: Warn = ignore) -> ShiftTests:
    """The requested shifts of the drive-cycle tables among ``files`` (only the ``tests`` ids when given); the
    gearbox is ``transmission`` or the tables' vehicle's. A test without a requested shift is a warning; one bad
    file does not stop the others, but none usable is the first one's error."""
    events, used, tables, vehicle_name, skipped, box = [], [], [], None, FileErrors(warn), None
    for f in files:
        try:
            art = artifacts.read_table(f, schema="decoded")
        except FmtvprocError as exc:
            skipped.add(exc, f)
            continue
        test_id = art.config.get("test", f.stem)
        if (tests and test_id not in tests) or art.config.get("kind", "drive_cycle") != "drive_cycle":
            continue
        vehicle_name = vehicle_name or art.config.get("vehicle")
        if transmission is None and vehicle_name is None:
            raise UsageError(f"{f}: the decoded table names no vehicle, so its gearbox is unknown",
                             hint="give --transmission (a config under configs/transmissions)")
        box = load_transmission(transmission or load_vehicle(vehicle_name).transmission)
        try:
            ev = request_events(art.table, test_id=test_id, n_gears=box.n_gears, path=f)
        except FmtvprocError as exc:
            skipped.add(exc, f)
            continue
        if ev.empty:
            warn(f"{f}: no requested shift in test {test_id}")
            continue
        events.append(ev)
        used.append(f)
        tables.append(art)
    skipped.report(used)
    if not events:
        raise NoResultError("no test with requested shifts", hint="give decoded drive-cycle tests (--test ID)")
    return ShiftTests(events=events, used=used, tables=tables, transmission=box)


def run_shifts(files: list[Path], *, folder: Path, campaign: str, model: str | None = None,
               tests: list[str] | None = None, transmission: str | None = None, warn: Warn = ignore,
               read: ShiftTests | None = None) -> ShiftsStage:
    """The shift schedule of the drive-cycle tables ``files`` (only the ``tests`` ids when given; the gearbox
    ``transmission`` or the vehicle's) into ``folder`` (the params folder), for the campaign named ``campaign``
    (the tables' key column): ``shift_schedule.parquet``, ``shift_events.parquet`` and the figures. ``model``:
    the analysis model of the gear comparison (default: the campaign's). ``read``: what :func:`read_tests` gave
    for ``files``, if the caller read them already."""
    from fmtvproc import plots
    from fmtvproc.sim.model import load_sim_model

    if read is None:
        read = read_tests(files, tests=tests, transmission=transmission, warn=warn)
    box, events, used, tables = read.transmission, read.events, read.used, read.tables
    result = analyse(pd.concat(events, ignore_index=True), n_gears=box.n_gears)
    keys = {"campaign": campaign}
    # the figures before the tables: make's targets are the tables, so a step stopped in between is redone
    plots.shift_histograms(result, folder / "figures" / "shift_histograms.png")
    model, _ = analysis_model(model, one_campaign(read.configs, used))
    sim_model = load_sim_model(model)
    params = sim_model.params()
    reference = None
    if sim_model.parts.schedule is not None and params.gear_ratio.size == box.n_gears:
        reference = (f"configs: {sim_model.parts.schedule.name}", params.up_kph, params.down_kph)
    plots.shift_schedule(result.table, folder / "figures" / "shift_schedule.png", reference)
    # study Figure 29: measured vs simulated gear over the correlation test
    up, down = schedule_arrays(result.table, box.n_gears)
    compare = next((a for a in tables if a.config.get("test") == COMPARED_TEST), tables[0])
    gears, agreement = gear_agreement(params, compare.table, up, down)
    plots.gear_comparison(gears.time_s, gears.vehicle_speed_kph, gears.measured_gear, gears.simulated_gear,
                          f"{compare.config.get('test')}: gear, measured vs simulated with the extracted schedule "
                          f"({100 * agreement:.1f} % agree)", folder / "figures" / "gear_comparison.png")
    target = artifacts.write_table(
        result.table, folder / "shift_schedule.parquet", schema="shift_schedule/1", units=UNITS,
        sources=artifacts.source_entries(used), config={"transmission": box.name, "tests": sorted(set(
            e.test.iloc[0] for e in events))},
        meta={"latency_s": result.latency_s, "skipped": list(result.skipped),
              "order_problems": list(result.order_problems), "speed_based": result.speed_based,
              "timing": result.timing.as_dict() if result.timing else None},
        keys=keys)
    # the events themselves, for a load-dependent schedule table should the load test ask for one
    events_path = artifacts.write_table(result.events, folder / "shift_events.parquet", schema="shift_events/1",
                                        units={"accel_kph_per_s": "km/h/s"}, sources=artifacts.source_entries(used),
                                        config={"transmission": box.name}, meta={"latency_s": result.latency_s},
                                        keys=keys)
    return ShiftsStage(result=result, tests=read, compared_test=str(compare.config.get("test")),
                       gear_agreement=agreement,
                       written={"shift_schedule": target, "shift_events": events_path})


def summary(stage: ShiftsStage) -> dict:
    """What ``fmtvproc --json shifts`` prints."""
    result, tm = stage.result, stage.result.timing
    return {"schedule": result.table.to_dict(orient="records"), "latency_s": result.latency_s,
            "skipped": list(result.skipped), "order_problems": list(result.order_problems),
            "speed_based": result.speed_based, "timing": tm.as_dict() if tm else None,
            "gear_agreement": stage.gear_agreement, "artifact": str(stage.written["shift_schedule"])}


def run(campaign: str | None = None, inputs: list[str] | None = None, *, out: Path | None = None,
        tests: list[str] | None = None, transmission: str | None = None, model: str | None = None,
        warn: Warn = ignore) -> ShiftsStage:
    """``fmtvproc shifts``: the tables the ``inputs`` patterns name (default: the ``campaign``'s decoded tables)
    into ``out`` (default: their build folder's params/, refused for some of its tables or ``tests``)."""
    given = stage_inputs(inputs, campaign_paths(campaign))
    folder = given.output(out, "params", option="--test" if tests else None)
    read = read_tests(given.files, tests=tests, transmission=transmission, warn=warn)
    return run_shifts(given.files, folder=folder, campaign=given.campaign(read.configs, read.used, folder),
                      model=model, read=read)
