"""The fuel-map stage (study §4.4, Appendix 1): the engine's fuel rate and BSFC map from a campaign's drive-cycle
tests, with the fuel meter's lag and the standing idle. Moved out of ``fmtvproc bsfc`` (issue 20): the command
finds the files and the folder and prints what :func:`run_bsfc` returns."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from fmtvproc import artifacts
from fmtvproc import bsfc as B
from fmtvproc.errors import FmtvprocError
from fmtvproc.paths import campaign_paths
from fmtvproc.stages.common import FileErrors, Warn, changed_options, ignore, stage_inputs


@dataclass(frozen=True)
class BsfcResult:
    filtered: B.FilterResult  # the steady-state filter's steps and kept samples, the meter lag
    fit: B.FitResult  # the 9-term fuel-rate fit
    table: object  # the fuel/BSFC grid (pandas.DataFrame)
    idle: B.StandingIdle | None  # the standing idle, None when too few samples show it
    written: dict  # artifact name -> path (the tables, then the figures)


def read_tests(files: list[Path], warn: Warn = ignore) -> tuple[list[tuple], list[Path], list[dict]]:
    """The drive-cycle tables among ``files`` (other kinds are passed over; one bad file does not stop the others,
    but none usable is the first one's error): ((test, table) pairs, their files, their configs)."""
    tables, used, configs, skipped = [], [], [], FileErrors(warn)
    for f in files:
        try:
            art = artifacts.read_table(f, schema="decoded")
            if art.config.get("kind", "drive_cycle") != "drive_cycle":
                continue
            B.combine_tests([(art.config.get("test", f.stem), art.table)])  # checks the channels, names the file
        except FmtvprocError as exc:
            skipped.add(exc, f)
            continue
        tables.append((art.config.get("test", f.stem), art.table))
        used.append(f)
        configs.append(art.config)
    skipped.report(used)
    return tables, used, configs


def run_bsfc(files: list[Path], *, folder: Path, campaign: str, meter_lag_s: float | None = None,
             torque_rate_max_pct_per_s: float = B.TORQUE_RATE_MAX_PCT_PER_S,
             min_torque_pct: float = B.MIN_TORQUE_PCT, max_speed_kph: float = B.MAX_SPEED_KPH,
             warn: Warn = ignore, read: tuple | None = None) -> BsfcResult:
    """The fuel map of the drive-cycle tables ``files`` into ``folder`` (the params folder), for the campaign
    named ``campaign`` (the tables' key column): ``bsfc_fit.parquet``, ``bsfc_map.parquet`` and their figures.
    ``meter_lag_s`` None estimates the meter's lag, 0 fits the meter as logged (the study). ``read``: what
    :func:`read_tests` gave for ``files``, if the caller read them already."""
    tables, used, _configs = read if read is not None else read_tests(files, warn)
    filt, fit, table = B.analyse(tables, meter_lag_s=meter_lag_s, torque_rate_max_pct_per_s=torque_rate_max_pct_per_s,
                                 min_torque_pct=min_torque_pct, max_speed_kph=max_speed_kph)
    for w in fit.warnings:
        warn(w)
    idle = B.standing_idle(tables)
    lag = filt.meter_lag
    config = {"torque_rate_max_pct_per_s": torque_rate_max_pct_per_s, "min_torque_pct": min_torque_pct,
              "max_speed_kph": max_speed_kph, "derivative_decimals": B.DERIVATIVE_DECIMALS,
              "meter_lag_s": meter_lag_s if meter_lag_s is not None else "estimated"}
    steps = filt.steps.to_dict(orient="records")
    sources = artifacts.source_entries(used)
    # the figures before the tables: make's targets are the tables, so a step stopped in between is redone
    from fmtvproc import plots

    residuals = plots.bsfc_residuals(fit, folder / "bsfc_residuals.png")
    contour = plots.bsfc_map(table, folder / "bsfc_map.png", points=filt.filtered)
    fit_path = artifacts.write_table(fit.coefficients, folder / "bsfc_fit.parquet", schema="bsfc_fit/1",
                                     sources=sources, config=config,
                                     meta={**fit.summary(), "steps": steps, "meter_lag": lag.summary(),
                                           "covariance_scaled_hac": fit.covariance_scaled_hac.tolist(),
                                           "hac_maxlags": B.HAC_MAXLAGS},
                                     keys={"campaign": campaign})
    map_path = artifacts.write_table(
        table, folder / "bsfc_map.parquet", schema="bsfc_map/1", sources=sources, config=config,
        meta={"steps": steps, "cells": B.CELL_FLAGS, "meter_lag": lag.summary(),
              "overrun": {"rule": "brake torque < 0 above idle + band: fuel 0 kg/h where actual % torque (SPN 513) "
                                  f"< {B.CUTOFF_INDICATED_PCT:g} % (cut off), else the T = 0 value; at and below "
                                  "idle + band the T = 0 value (fmtvproc.bsfc.trace_fuel_kgph)",
                          "idle_speed_rpm": B.IDLE_SPEED_RPM, "band_rpm": B.OVERRUN_BAND_RPM,
                          "cutoff_indicated_pct": B.CUTOFF_INDICATED_PCT},
              "idle": idle.as_dict() if idle else None, "standing_anchor": fit.standing_anchor},
        keys={"campaign": campaign})
    return BsfcResult(filtered=filt, fit=fit, table=table, idle=idle,
                      written={"bsfc_map": map_path, "bsfc_fit": fit_path, "bsfc_residuals": residuals,
                               "bsfc_contour": contour})


def summary(res: BsfcResult) -> dict:
    """What ``fmtvproc --json bsfc`` prints."""
    idle = res.idle
    return {"steps": res.filtered.steps.to_dict(orient="records"), **res.fit.summary(),
            "meter_lag": res.filtered.meter_lag.summary(), "idle": idle.as_dict() if idle else None,
            "coefficients": res.fit.coefficients.to_dict(orient="records"),
            "artifacts": [str(res.written["bsfc_map"]), str(res.written["bsfc_fit"])]}


def run(campaign: str | None = None, inputs: list[str] | None = None, *, out: Path | None = None,
        meter_lag_s: float | None = None, torque_rate_max_pct_per_s: float = B.TORQUE_RATE_MAX_PCT_PER_S,
        min_torque_pct: float = B.MIN_TORQUE_PCT, max_speed_kph: float = B.MAX_SPEED_KPH,
        warn: Warn = ignore) -> BsfcResult:
    """``fmtvproc bsfc``: the tables the ``inputs`` patterns name (default: the ``campaign``'s decoded tables)
    into ``out`` (default: their build folder's params/, refused for some of its tables or other settings than
    the pipeline's)."""
    given = stage_inputs(inputs, campaign_paths(campaign))
    folder = given.output(out, "params", option=changed_options(
        ("--torque-rate-max", torque_rate_max_pct_per_s != B.TORQUE_RATE_MAX_PCT_PER_S),
        ("--min-torque", min_torque_pct != B.MIN_TORQUE_PCT), ("--max-speed", max_speed_kph != B.MAX_SPEED_KPH),
        ("--meter-lag", meter_lag_s is not None)))
    read = read_tests(given.files, warn)
    return run_bsfc(given.files, folder=folder, campaign=given.campaign(read[2], read[1], folder),
                    meter_lag_s=meter_lag_s, torque_rate_max_pct_per_s=torque_rate_max_pct_per_s,
                    min_torque_pct=min_torque_pct, max_speed_kph=max_speed_kph, warn=warn, read=read)
