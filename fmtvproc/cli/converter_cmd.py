"""``fmtvproc converter``: the torque converter's curve, the lock-up speeds and the driveline from the campaign."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated

import numpy as np
import pandas as pd
import typer

from fmtvproc import artifacts, plots
from fmtvproc import converter as C
from fmtvproc.cli.inputs import stage_inputs
from fmtvproc.cli.output import OPTIONS, FileErrors, emit
from fmtvproc.config import load_engine, load_transmission, load_vehicle
from fmtvproc.errors import FmtvprocError, InputDataError, NoResultError, UsageError
from fmtvproc.paths import campaign_paths
from fmtvproc.sim.fitted import read_road_load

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
    cycles, every, used, configs, vehicle_name, skipped = [], [], [], [], None, FileErrors()
    for f in given.files:
        try:
            art = artifacts.read_table(f, schema="decoded", required=REQUIRED)
        except FmtvprocError as exc:
            skipped.add(exc, f)
            continue
        every.append(art.table)
        test_id = art.config.get("test", f.stem)
        if (test and test_id not in test) or art.config.get("kind", "drive_cycle") != "drive_cycle":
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
    parasitic, n_neutral = C.parasitic_idle_torque(every, dl)
    prepared = [C.prepare(t, dl, 0.0 if math.isnan(parasitic) else parasitic) for _, t in cycles]
    mass = C.locked_mass(prepared, dl)
    samples = pd.concat([C.samples(p, dl, tid) for p, (tid, _) in zip(prepared, cycles, strict=True)],
                        ignore_index=True)
    outliers = C.standing_outliers(samples)
    samples = samples[~samples["test"].isin(outliers)].reset_index(drop=True)
    tc = box.torque_converter
    config_curve = C.ConfigCurve(np.asarray(tc.speed_ratio, float), np.asarray(tc.torque_ratio, float),
                                 np.asarray(tc.capacity_factor_rpm_per_sqrt_nm, float))
    curve = C.fit_curve(samples, dl, mass, config_curve, torque_step_nm=0.01 * engine.reference_torque_nm)
    lockup = C.lockup_speeds(prepared, dl.n_gears)
    efficiency = C.steady_efficiency(prepared, dl, mass.output_mass_kg)
    driveline = lockup.merge(efficiency, on="gear")
    driveline["config_lockup_kph"] = box.torque_converter.lockup_speed_kph
    keys = {"campaign": given.campaign(configs, used, folder)}
    meta = {"output_mass_kg": mass.output_mass_kg, "output_mass_se_kg": mass.se_kg,
            "config_output_mass_kg": mass.config_output_mass_kg, "mass_samples": mass.n_samples,
            "parasitic_idle_nm": None if math.isnan(parasitic) else parasitic, "neutral_idle_samples": n_neutral,
            "converter_samples": int(len(samples)), "roadload": str(rl_path),
            "left_out": {t: f"K standing in drive {100 * (r - 1):+.1f} % off the other tests' (a load of its own)"
                         for t, r in outliers.items()}}
    config = {"transmission": box.name, "vehicle": vehicle.name, "tests": sorted(t for t, _ in cycles)}
    sources = artifacts.source_entries([*used, rl_path])
    plots.converter_curve(curve, samples.assign(k=samples["engine_speed_rpm"] / np.sqrt(samples["pump_torque_nm"]),
                                                tr=C.turbine_torque_nm(samples, dl, mass.output_mass_kg)
                                                / samples["pump_torque_nm"]),
                          f"{box.torque_converter.name}: fitted from {len(cycles)} drive-cycle tests "
                          f"({len(samples)} samples in converter mode)", folder / "figures" / "converter.png")
    target = artifacts.write_table(curve, folder / "converter.parquet", schema="converter/1", units=CURVE_UNITS,
                                   sources=sources, config=config, meta=meta, keys=keys)
    drive = artifacts.write_table(driveline, folder / "driveline.parquet", schema="driveline/1",
                                  units=DRIVELINE_UNITS, sources=sources, config=config, meta=meta, keys=keys)
    emit({"curve": curve.to_dict(orient="records"), "driveline": driveline.to_dict(orient="records"), **meta,
          "artifacts": [str(target), str(drive)]},
         _lines(curve, driveline, mass, parasitic, n_neutral, meta["left_out"], target, drive))


def _lines(curve, driveline, mass, parasitic, n_neutral, left_out, target, drive) -> list[str]:
    cov = curve[curve["covered"]]
    lines = [f"output mass from locked accelerations: {mass.output_mass_kg:.0f} ± {mass.se_kg:.0f} kg (configs "
             f"{mass.config_output_mass_kg:.0f} kg)",
             ("accessory load at idle in neutral: none found (no neutral idle in the tests): an accessory load "
              "reads as converter load" if math.isnan(parasitic) else
              f"accessory load at idle in neutral: {parasitic:.1f} N·m ({n_neutral} samples), taken off the pump")]
    if cov.empty:
        lines.append("no speed ratio covered by both K and TR")
    else:
        lines.append(f"covered speed ratio {cov['sr'].min():.2f}-{cov['sr'].max():.2f} (K and TR; elsewhere the "
                     "configs' shape, scaled)")
    lines.append("  SR    K [rpm/√(N·m)]        TR           configs K / TR   source")
    for r in curve.itertuples():
        k_se = "" if math.isnan(r.k_factor_se_rpm_per_sqrt_nm) else f"± {r.k_factor_se_rpm_per_sqrt_nm:4.1f}"
        tr_se = "" if math.isnan(r.tr_se) else f"± {r.tr_se:5.3f}"
        lines.append(f"  {r.sr:.2f}  {r.k_factor_rpm_per_sqrt_nm:6.1f} {k_se:7}  {r.tr:5.3f} {tr_se:8}  "
                     f"{r.config_k_factor_rpm_per_sqrt_nm:6.1f} / {r.config_tr:5.3f}  {r.source_k}/{r.source_tr}")
    for r in driveline.itertuples():
        if r.n_lockups or r.n_steady:
            lock = (f"lock-up {r.lockup_kph:5.2f} km/h ({r.n_lockups}; configs {r.config_lockup_kph:g})"
                    if r.n_lockups else "no lock-up seen")
            eff = (f"efficiency implied {r.efficiency_implied:.3f} (configs {r.efficiency_config:.3f}, "
                   f"{r.n_steady} steady samples)" if r.n_steady else "")
            lines.append(f"gear {r.gear}: {lock}; {eff}")
    lines += [f"left out of the curve: {t}: {why}" for t, why in left_out.items()]
    lines += [f"curve: {target}", f"driveline: {drive}"]
    return lines
