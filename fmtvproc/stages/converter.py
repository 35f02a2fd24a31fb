"""The converter stage (study §5.2.2, Figure 20): the torque converter's capacity factor and torque ratio from a
campaign's drive-cycle tests, the lock-up speed per gear, the output mass and the driveline efficiency steady
driving implies. Moved out of ``fmtvproc converter`` (issue 20): the command finds the files and the folder and
prints what :func:`run_converter` returns."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fmtvproc import artifacts
from fmtvproc import converter as C
from fmtvproc.config import load_engine, load_transmission, load_vehicle
from fmtvproc.errors import FmtvprocError, InputDataError, NoResultError, UsageError
from fmtvproc.fitted_io import read_road_load
from fmtvproc.paths import campaign_paths
from fmtvproc.stages.common import FileErrors, Warn, ignore, stage_inputs

CURVE_UNITS = {"sr": "1", "tr": "1", "tr_se": "1", "config_tr": "1", "k_factor_rpm_per_sqrt_nm": "rpm/sqrt(N*m)",
               "k_factor_se_rpm_per_sqrt_nm": "rpm/sqrt(N*m)", "config_k_factor_rpm_per_sqrt_nm": "rpm/sqrt(N*m)"}
DRIVELINE_UNITS = {"efficiency_implied": "1", "efficiency_config": "1"}
REQUIRED = ("time_s", "vehicle_speed_kph", "engine_speed_rpm", "engine_torque_nm", "accel_pedal_pct", "gear_current",
            "tc_lockup")


@dataclass(frozen=True)
class ConverterTests:
    """What :func:`read_tests` found: the drive cycles (test, table) with their files and configs, the other
    tests' tables (the coast-downs' neutral idle) with theirs, and the tables' vehicle."""

    cycles: list[tuple]
    used: list[Path]
    configs: list[dict]
    others: list
    other_paths: list[Path]
    vehicle: str


@dataclass(frozen=True)
class ConverterStage:
    result: C.ConverterResult
    meta: dict  # the artifacts' metadata
    written: dict  # artifact name -> path


def read_tests(files: list[Path], *, tests: list[str] | None = None, warn: Warn = ignore) -> ConverterTests:
    """The drive-cycle tables among ``files`` (only the ``tests`` ids when given) and the others; one bad file does
    not stop the others, but none usable is the first one's error."""
    cycles, others, other_paths, used, configs, vehicle_name, skipped = [], [], [], [], [], None, FileErrors(warn)
    for f in files:
        try:
            art = artifacts.read_table(f, schema="decoded", required=REQUIRED)
        except FmtvprocError as exc:
            skipped.add(exc, f)
            continue
        test_id = art.config.get("test", f.stem)
        if art.config.get("kind", "drive_cycle") != "drive_cycle":
            others.append(art.table)
            other_paths.append(f)
            continue
        if tests and test_id not in tests:
            continue
        vehicle_name = vehicle_name or art.config.get("vehicle")
        cycles.append((test_id, art.table))
        used.append(f)
        configs.append(art.config)
    skipped.report(used)
    if not cycles:
        raise NoResultError("no drive-cycle test", hint="give decoded drive-cycle tests (--test ID)")
    if vehicle_name is None:
        raise UsageError(f"{used[0]}: the decoded table names no vehicle, so its driveline is unknown",
                         hint="decode with a manifest that names the vehicle")
    return ConverterTests(cycles=cycles, used=used, configs=configs, others=others, other_paths=other_paths,
                          vehicle=vehicle_name)


def run_converter(files: list[Path], *, roadload: Path, folder: Path, campaign: str,
                  tests: list[str] | None = None, warn: Warn = ignore,
                  read: ConverterTests | None = None) -> ConverterStage:
    """The converter of the drive-cycle tables among ``files`` (only the ``tests`` ids when given; the others for
    the neutral idle), through the coast-down's road load at ``roadload``, into ``folder`` (the params folder),
    for the campaign named ``campaign`` (the tables' key column): ``converter.parquet``, ``driveline.parquet`` and
    the figure. ``read``: what :func:`read_tests` gave for ``files``, if the caller read them already."""
    from fmtvproc import plots

    if read is None:
        read = read_tests(files, tests=tests, warn=warn)
    if not roadload.is_file():
        raise InputDataError(f"no road load at {roadload}", path=roadload,
                             hint="run fmtvproc coastdown first, or give --roadload")
    rl = read_road_load(roadload)
    vehicle = load_vehicle(read.vehicle)
    box = load_transmission(vehicle.transmission)
    if box.torque_converter is None:
        raise NoResultError(f"the gearbox {box.name} has no torque converter", hint="the converter stage is for "
                                                                                      "automatics")
    engine = load_engine(vehicle.engine)
    f2 = rl.f2_mech_n_per_kph2 + rl.f2_aero_n_per_kph2
    dl = C.Driveline.from_configs(vehicle, box, engine, (rl.f0_n, rl.f1_n_per_kph, f2))
    tc = box.torque_converter
    config_curve = C.ConfigCurve(np.asarray(tc.speed_ratio, float), np.asarray(tc.torque_ratio, float),
                                 np.asarray(tc.capacity_factor_rpm_per_sqrt_nm, float))
    r = C.analyse(read.cycles, read.others, dl, config_curve, torque_step_nm=0.01 * engine.reference_torque_nm,
                  config_lockup_kph=tc.lockup_speed_kph)
    keys = {"campaign": campaign}
    meta = {"output_mass_kg": r.mass.output_mass_kg, "output_mass_se_kg": r.mass.se_kg,
            "config_output_mass_kg": r.mass.config_output_mass_kg, "mass_samples": r.mass.n_samples,
            "parasitic_w": r.parasitic_w, "parasitic_source": r.parasitic_source,
            "neutral_idle_samples": r.neutral_samples, "converter_samples": int(len(r.samples)),
            "left_out": r.left_out}
    config = {"transmission": box.name, "vehicle": vehicle.name, "tests": sorted(t for t, _ in read.cycles)}
    sources = artifacts.source_entries([*read.used, *read.other_paths, roadload])
    # the figure before the tables: make's targets are the tables, so a step stopped in between is redone
    plots.converter_curve(r.curve, r.samples, f"{tc.name}: fitted from {len(read.cycles) - len(r.left_out)} "
                          f"drive-cycle tests ({len(r.samples)} samples in converter mode)",
                          folder / "figures" / "converter.png")
    target = artifacts.write_table(r.curve, folder / "converter.parquet", schema="converter/1", units=CURVE_UNITS,
                                   sources=sources, config=config, meta=meta, keys=keys)
    drive = artifacts.write_table(r.driveline, folder / "driveline.parquet", schema="driveline/1",
                                  units=DRIVELINE_UNITS, sources=sources, config=config, meta=meta, keys=keys)
    return ConverterStage(result=r, meta=meta, written={"converter": target, "driveline": drive})


def summary(stage: ConverterStage) -> dict:
    """What ``fmtvproc --json converter`` prints."""
    r = stage.result
    return {"curve": r.curve.to_dict(orient="records"), "driveline": r.driveline.to_dict(orient="records"),
            **stage.meta, "artifacts": [str(stage.written["converter"]), str(stage.written["driveline"])]}


def run(campaign: str | None = None, inputs: list[str] | None = None, *, out: Path | None = None,
        tests: list[str] | None = None, roadload: Path | None = None, warn: Warn = ignore) -> ConverterStage:
    """``fmtvproc converter``: the tables the ``inputs`` patterns name (default: the ``campaign``'s decoded
    tables), through the road load ``roadload`` (default: the campaign's params/roadload.parquet), into ``out``
    (default: their build folder's params/, refused for some of its tables or ``tests``)."""
    paths = campaign_paths(campaign)
    given = stage_inputs(inputs, paths)
    folder = given.output(out, "params", option="--test" if tests else None)
    read = read_tests(given.files, tests=tests, warn=warn)
    return run_converter(given.files, roadload=roadload or paths.stage_dir("params") / "roadload.parquet",
                         folder=folder, campaign=given.campaign(read.configs, read.used, folder), read=read)
