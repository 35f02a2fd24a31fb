"""``fmtvproc shifts``: the speed-based shift schedule from the requested-shift events of decoded tests."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import pandas as pd
import typer

from fmtvproc import artifacts, plots
from fmtvproc.cli.inputs import analysis_model, one_campaign, stage_inputs
from fmtvproc.cli.output import OPTIONS, FileErrors, emit, warn
from fmtvproc.config import load_transmission, load_vehicle
from fmtvproc.errors import FmtvprocError, NoResultError, UsageError
from fmtvproc.paths import campaign_paths
from fmtvproc.shifts import analyse, gear_agreement, request_events, schedule_arrays
from fmtvproc.sim.model import load_sim_model

UNITS = {"slope_tq_kph_per_pct": "km/h/%", "slope_app_kph_per_pct": "km/h/%"}


def shifts(
    inputs: Annotated[list[str] | None, typer.Argument(help="decoded tables (default build/<campaign>/decoded)")]
    = None,
    test: Annotated[list[str] | None, typer.Option("--test", help="only these test ids (repeatable)")] = None,
    transmission: Annotated[str | None, typer.Option("--transmission", help="gearbox config (default: the "
                                                     "vehicle's)")] = None,
    out: Annotated[Path | None, typer.Option("--out", help="params folder (default build/<campaign>/params)")]
    = None,
    model: Annotated[str | None, typer.Option("--model", help="model for the gear comparison (Figure 29; default: "
                                              "the manifest's, or the one model of the campaign's vehicle)")] = None,
):
    """Extract the shift schedule (study §4.4): requested shifts per gear pair, the mean speed after removing the
    request latency, skipped pairs, the order check, and whether the schedule depends on load."""
    paths = campaign_paths(OPTIONS.campaign)
    given = stage_inputs(inputs, paths)
    folder = given.output(out, "params", option="--test" if test else None)
    events, used, tables, vehicle_name, skipped = [], [], [], None, FileErrors()
    for f in given.files:
        try:
            art = artifacts.read_table(f, schema="decoded")
        except FmtvprocError as exc:
            skipped.add(exc, f)
            continue
        test_id = art.config.get("test", f.stem)
        if (test and test_id not in test) or art.config.get("kind", "drive_cycle") != "drive_cycle":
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
    result = analyse(pd.concat(events, ignore_index=True), n_gears=box.n_gears)
    keys = {"campaign": given.campaign([t.config for t in tables], used, folder)}
    # the figures before the tables: make's targets are the tables, so a step stopped in between is redone
    plots.shift_histograms(result, folder / "figures" / "shift_histograms.png")
    model, _ = analysis_model(model, one_campaign([t.config for t in tables], used))
    sim_model = load_sim_model(model)
    params = sim_model.params()
    reference = None
    if sim_model.parts.schedule is not None and params.gear_ratio.size == box.n_gears:
        reference = (f"configs: {sim_model.parts.schedule.name}", params.up_kph, params.down_kph)
    plots.shift_schedule(result.table, folder / "figures" / "shift_schedule.png", reference)
    # study Figure 29: measured vs simulated gear over the correlation test (021909_0003 in the study)
    up, down = schedule_arrays(result.table, box.n_gears)
    compare = next((a for a in tables if a.config.get("test") == "021909_0003"), tables[0])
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
    artifacts.write_table(result.events, folder / "shift_events.parquet", schema="shift_events/1",
                          units={"accel_kph_per_s": "km/h/s"}, sources=artifacts.source_entries(used),
                          config={"transmission": box.name}, meta={"latency_s": result.latency_s},
                          keys=keys)
    lines = [f"{len(result.events)} requested shifts in {len(used)} tests; request latency {result.latency_s:.3f} s "
             "(estimated)", "shift event  speed [km/h]  median  std   n"]
    for r in result.table.itertuples():
        lines.append(f"{r.direction:>4} {r.from_gear}-{r.to_gear}     {r.speed_kph:8.2f}  {r.median_kph:6.2f} "
                     f"{r.std_kph:5.2f} {r.count:4d}")
    lines.append("skipped: " + (", ".join(result.skipped) or "none"))
    lines.append("order check: " + ("; ".join(result.order_problems) or "ordered"))
    lines.append("schedule is " + ("speed-based (no load slope matters)" if result.speed_based
                                   else "LOAD-DEPENDENT: shift speed rises with torque/pedal (see slopes)"))
    tm = result.timing
    lines.append(f"shift timing: the gearbox shifts {tm.delay_s:.2f} s after passing its speed (request latency less "
                 f"a decode lag of {tm.decode_lag_s:.3f} s, {tm.onset_events} upshifts), a shift takes "
                 f"{tm.duration_s:.2f} s ({tm.completion_events} shifts); the simulator takes both" if tm else
                 "shift timing: too few upshifts in lock-up to read it; models keep their own")
    lines.append(f"simulated gear with this schedule agrees with the measured one on {100 * agreement:.1f} % of the "
                 f"moving samples of {compare.config.get('test')}")
    lines.append(f"schedule: {target}")
    emit({"schedule": result.table.to_dict(orient="records"), "latency_s": result.latency_s,
          "skipped": list(result.skipped), "order_problems": list(result.order_problems),
          "speed_based": result.speed_based, "timing": tm.as_dict() if tm else None, "gear_agreement": agreement,
          "artifact": str(target)}, lines)
