"""``fmtvproc converter``: the torque converter's curve, the lock-up speeds and the driveline from the campaign."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated

import numpy as np
import typer

from fmtvproc import artifacts, plots
from fmtvproc import converter as C
from fmtvproc.cli.inputs import stage_inputs
from fmtvproc.cli.output import OPTIONS, FileErrors, emit
from fmtvproc.config import load_engine, load_transmission, load_vehicle
from fmtvproc.errors import FmtvprocError, InputDataError, NoResultError, UsageError
from fmtvproc.fitted_io import read_road_load
from fmtvproc.paths import campaign_paths

CURVE_UNITS = {"sr": "1", "tr": "1", "tr_se": "1", "config_tr": "1", "k_factor_rpm_per_sqrt_nm": "rpm/sqrt(N*m)",
               "k_factor_se_rpm_per_sqrt_nm": "rpm/sqrt(N*m)", "config_k_factor_rpm_per_sqrt_nm": "rpm/sqrt(N*m)"}
DRIVELINE_UNITS = {"efficiency_implied": "1", "efficiency_config": "1"}
REQUIRED = ("time_s", "vehicle_speed_kph", "engine_speed_rpm", "engine_torque_nm", "accel_pedal_pct", "gear_current",
            "tc_lockup")


def converter(
    inputs: Annotated[list[str] | None, typer.Argument(help="decoded tables (default build/<campaign>/decoded)")]
    = None,
    test: Annotated[list[str] | None, typer.Option("--test", help="only these drive-cycle test ids (repeatable)")]
    = None,
    roadload: Annotated[Path | None, typer.Option("--roadload", help="the coast-down's road load (default "
                                                  "build/<campaign>/params/roadload.parquet)")] = None,
    out: Annotated[Path | None, typer.Option("--out", help="params folder (default build/<campaign>/params)")]
    = None,
):
    """Fit the torque converter from the drive-cycle tests (study §5.2.2, Figure 20): capacity factor K and torque
    ratio against speed ratio where the truck ran unlocked, the lock-up speed per gear, the output mass and the
    driveline efficiency steady driving implies."""
    paths = campaign_paths(OPTIONS.campaign)
    given = stage_inputs(inputs, paths)
    folder = given.output(out, "params", option="--test" if test else None)
    rl_path = roadload or paths.stage_dir("params") / "roadload.parquet"
    if not rl_path.is_file():
        raise InputDataError(f"no road load at {rl_path}", path=rl_path,
                             hint="run fmtvproc coastdown first, or give --roadload")
    rl = read_road_load(rl_path)
    cycles, others, other_paths, used, configs, vehicle_name, skipped = [], [], [], [], [], None, FileErrors()
    for f in given.files:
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
        if test and test_id not in test:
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
    vehicle = load_vehicle(vehicle_name)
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
    r = C.analyse(cycles, others, dl, config_curve, torque_step_nm=0.01 * engine.reference_torque_nm,
                  config_lockup_kph=tc.lockup_speed_kph)
    keys = {"campaign": given.campaign(configs, used, folder)}
    meta = {"output_mass_kg": r.mass.output_mass_kg, "output_mass_se_kg": r.mass.se_kg,
            "config_output_mass_kg": r.mass.config_output_mass_kg, "mass_samples": r.mass.n_samples,
            "parasitic_w": r.parasitic_w, "parasitic_source": r.parasitic_source,
            "neutral_idle_samples": r.neutral_samples, "converter_samples": int(len(r.samples)),
            "left_out": r.left_out}
    config = {"transmission": box.name, "vehicle": vehicle.name, "tests": sorted(t for t, _ in cycles)}
    sources = artifacts.source_entries([*used, *other_paths, rl_path])
    # the figure before the tables: make's targets are the tables, so a step stopped in between is redone
    plots.converter_curve(r.curve, r.samples, f"{tc.name}: fitted from {len(cycles) - len(r.left_out)} drive-cycle "
                          f"tests ({len(r.samples)} samples in converter mode)", folder / "figures" / "converter.png")
    target = artifacts.write_table(r.curve, folder / "converter.parquet", schema="converter/1", units=CURVE_UNITS,
                                   sources=sources, config=config, meta=meta, keys=keys)
    drive = artifacts.write_table(r.driveline, folder / "driveline.parquet", schema="driveline/1",
                                  units=DRIVELINE_UNITS, sources=sources, config=config, meta=meta, keys=keys)
    emit({"curve": r.curve.to_dict(orient="records"), "driveline": r.driveline.to_dict(orient="records"), **meta,
          "artifacts": [str(target), str(drive)]}, _lines(r, target, drive))


def _lines(r: C.ConverterResult, target: Path, drive: Path) -> list[str]:
    curve, driveline, mass = r.curve, r.driveline, r.mass
    cov = curve[curve["covered"]]
    parasitic = {
        "neutral idle": f"accessory load from the engine idling in neutral ({r.neutral_samples} samples): "
                        f"{r.parasitic_w / 1000:.2f} kW, taken off the pump",
        "none": "accessory load: not known (no test idles in neutral): any reads as converter load, K and TR low "
                "(3 kW: K at stall about 10 % low)"}[r.parasitic_source]
    lines = [f"output mass from locked accelerations: {mass.output_mass_kg:.0f} ± {mass.se_kg:.0f} kg (configs "
             f"{mass.config_output_mass_kg:.0f} kg)", parasitic]
    if cov.empty:
        lines.append("no speed ratio covered by both K and TR")
    else:
        lines.append(f"covered speed ratio {cov['sr'].min():.2f}-{cov['sr'].max():.2f} (K and TR; elsewhere the "
                     "configs' shape, scaled)")
    lines.append("  SR    K [rpm/√(N·m)]        TR           configs K / TR   source")
    for n in curve.itertuples():
        k_se = "" if math.isnan(n.k_factor_se_rpm_per_sqrt_nm) else f"± {n.k_factor_se_rpm_per_sqrt_nm:4.1f}"
        tr_se = "" if math.isnan(n.tr_se) else f"± {n.tr_se:5.3f}"
        lines.append(f"  {n.sr:.2f}  {n.k_factor_rpm_per_sqrt_nm:6.1f} {k_se:7}  {n.tr:5.3f} {tr_se:8}  "
                     f"{n.config_k_factor_rpm_per_sqrt_nm:6.1f} / {n.config_tr:5.3f}  {n.source_k}/{n.source_tr}")
    for g in driveline.itertuples():
        if g.n_lockups or g.n_steady:
            lock = (f"lock-up {g.lockup_kph:5.2f} km/h ({g.n_lockups}; configs {g.config_lockup_kph:g})"
                    if g.n_lockups else "no lock-up seen")
            eff = (f"efficiency implied {g.efficiency_implied:.3f} (configs {g.efficiency_config:.3f}, "
                   f"{g.n_steady} steady samples)" if g.n_steady else "")
            lines.append(f"gear {g.gear}: {lock}; {eff}")
    lines += [f"left out of the curve: {t}: {why}" for t, why in r.left_out.items()]
    lines += [f"curve: {target}", f"driveline: {drive}"]
    return lines
