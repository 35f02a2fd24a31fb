"""The variants stage (study §7, Figures 42-52): the transmission-variant study with its uncertainty band, the
assumptions' sensitivity and the readings of the study's own tables. Moved out of ``fmtvproc variants`` (issue 20):
the command resolves the campaign's folders and prints what :func:`run_variants` returns."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import numpy as np

from fmtvproc import artifacts, plots
from fmtvproc import variants as V
from fmtvproc.config import load_cycle, load_shift_schedule, load_transmission, load_variant_study
from fmtvproc.errors import UsageError
from fmtvproc.optimize import OptimizerSettings
from fmtvproc.paths import campaign_paths
from fmtvproc.progress import Progress
from fmtvproc.sim import assumptions as A
from fmtvproc.sim.model import load_sim_model
from fmtvproc.stages.common import Warn, changed_options, correlated_inputs, default_output, fitted_inputs, ignore

#: [km/h] speeds of the road-load / wheel-power figure (study Figures 45/46 run to about 100 km/h)
POWER_SPEEDS_KPH = np.arange(0.0, 100.5, 1.0)


def run_variants(*, folder: Path, params_dir: Path, gap_dir: Path, study: str = "study_s7",
                 cycles: Iterable[str] | None = None, draws: int | None = None, fitted: bool = True,
                 correlated: bool = True, workers: int = 2, warn: Warn = ignore,
                 progress: Progress | None = None) -> dict:
    """The variant study ``study`` (configs/variants name or path) on ``cycles`` (default the study's), on the
    campaign's fitted parameters in ``params_dir`` (when ``fitted``) with the gap stage's accepted vehicle effects
    from ``gap_dir`` (when ``correlated``), ``draws`` parameter draws for the band (default the study's); its
    artifacts and figures in ``folder``. Returns the summary the command prints."""
    progress = progress or ignore
    cfg = load_variant_study(study)
    if draws is not None:
        cfg = V.with_draws(cfg, draws)
    models = {v.model: load_sim_model(v.model) for v in cfg.variants}
    names = list(dict.fromkeys([cfg.optimize_cycle, *(cycles or cfg.cycles)]))
    drive_cycles = {n: load_cycle(n) for n in names}
    campaign, measured, sources = fitted_inputs(params_dir, fitted, warn)
    campaign = correlated_inputs(campaign, gap_dir, correlated, warn)
    if campaign is not None:
        sources = [*dict.fromkeys([*sources, *campaign.sources])]
    effects = list(campaign.correlated) if campaign is not None else []
    if campaign is None and cfg.draws > 0:
        warn("no uncertainty band without the fitted parameters (--no-fitted)")
    setups, notes = V.prepare(cfg, models, drive_cycles[cfg.optimize_cycle], campaign=campaign, measured=measured,
                              settings=OptimizerSettings(), workers=workers, progress=progress)
    progress(f"{len(setups)} variants over {', '.join(drive_cycles)}, {cfg.draws if campaign else 0} draws")
    table, draw_table, traces = V.evaluate(cfg, setups, drive_cycles, campaign=campaign, workers=workers,
                                           progress=progress)
    base_row = table[(table.cycle == cfg.optimize_cycle) & (table.variant == cfg.baseline)].iloc[0]
    printed = {n: load_shift_schedule(n) for rd in cfg.readings for n in rd.schedules}
    boxes = {t: load_transmission(t) for rd in cfg.readings for t in rd.transmissions}
    readings = V.readings(cfg, setups, models, drive_cycles[cfg.optimize_cycle], float(base_row.fuel_g),
                          float(base_row.distance_km), campaign=campaign,
                          schedules=printed, transmissions=boxes, workers=workers, progress=progress)
    notes += V.following_notes(table)
    spreads = campaign.spreads() if campaign is not None else A.Spreads({})
    sensitivity = V.sensitivity(cfg, setups, drive_cycles[cfg.optimize_cycle], spreads, table, workers=workers,
                                progress=progress)
    inputs = [cfg.path, *(m.path for m in models.values()), *(c.path for c in drive_cycles.values()), *sources,
              *(s.path for s in printed.values())]
    src = artifacts.source_entries(dict.fromkeys(inputs))
    converter = campaign.converter.transmission if campaign is not None and campaign.converter is not None else None
    config = {"study": cfg.name, "baseline": cfg.baseline, "optimize_cycle": cfg.optimize_cycle,
              "cycles": list(drive_cycles), "draws": cfg.draws if campaign else 0, "seed": cfg.seed,
              "fitted": fitted, "correlated": effects, "converter": converter}
    points, iterations, curves = V.optimizer_tables(setups)
    # the figures before the tables: make's targets are the tables, so a step stopped in between is redone
    figures = []
    base_label = setups[cfg.baseline].variant.label
    for cname in drive_cycles:
        figures.append(plots.variants_fuel(table, cname, base_label, f"{cfg.name} over {cname}: end-of-cycle fuel "
                                           f"and the reduction against {base_label}",
                                           folder / "variants" / f"fuel_{cname}.png"))
        figures.append(plots.cumulative_fuel({s.variant.label: traces[(n, cname)] for n, s in setups.items()},
                                             f"{cfg.name}: cumulative fuel over {cname}",
                                             folder / "variants" / f"cumulative_fuel_{cname}.png"))
    for n, s in setups.items():
        if s.optimization is not None:
            figures.append(plots.optimizer_curves(s.optimization.points, s.optimization.curves,
                                                  f"{s.variant.label}: last sweep per shift point",
                                                  folder / "variants" / f"optimizer_{n}.png"))
    if len(sensitivity):
        opt = table[table.cycle == cfg.optimize_cycle]
        figures.append(plots.tornado(sensitivity, {n: s.variant.label for n, s in setups.items()},
                                     dict(zip(opt.variant, opt.study_reduction_pct, strict=True)),
                                     {r.variant: (r.reduction_lo_pct, r.reduction_hi_pct) for r in opt.itertuples()},
                                     f"{cfg.name}: what each assumption alone moves (2.5-97.5 %), "
                                     f"{cfg.optimize_cycle}, against {cfg.baseline}",
                                     folder / "variants" / f"tornado_{cfg.optimize_cycle}.png"))
    power = V.power_figures(cfg, setups, POWER_SPEEDS_KPH)
    for n, t in power.items():
        figures.append(plots.road_load_power(t, f"{setups[n].variant.label}: road load and top-gear wheel power",
                                             folder / "variants" / f"road_load_power_{n}.png"))
    written = [
        artifacts.write_table(table, folder / "variants.parquet", schema="variants/1", sources=src, config=config,
                              meta={"notes": notes, "band_pct": list(V.BAND_PCT),
                                    "model": V.model_words(fitted, effects, converter)}),
        artifacts.write_table(V.schedules_table(setups), folder / "variants_schedules.parquet",
                              schema="variant_schedules/1", sources=src, config=config),
        artifacts.write_table(points, folder / "variants_optimizer.parquet", schema="optimizer_points/1",
                              sources=src, config=config, meta={"iterations": iterations.to_dict(orient="records")}),
        artifacts.write_table(curves, folder / "variants_optimizer_curves.parquet", schema="optimizer_curves/1",
                              sources=src, config=config),
        artifacts.write_table(readings, folder / "variants_readings.parquet", schema="variant_readings/1",
                              sources=src, config=config),
        artifacts.write_table(draw_table, folder / "variants_draws.parquet", schema="variant_draws/1",
                              sources=src, config=config),
        artifacts.write_table(sensitivity, folder / "variants_sensitivity.parquet", schema="variant_sensitivity/1",
                              sources=src, config=config, meta={"z": V.SENSITIVITY_Z}),
    ]
    for note in notes:
        warn(note)
    summary = {"study": cfg.name, "baseline": cfg.baseline, "correlated": effects,
               "table": table.to_dict(orient="records"),
               "readings": readings.to_dict(orient="records"), "notes": notes,
               "sensitivity": sensitivity.to_dict(orient="records"),
               "optimizations": {n: s.optimization.summary() for n, s in setups.items() if s.optimization},
               "artifacts": [str(w) for w in written], "figures": [str(f) for f in figures],
               "optimize_cycle": cfg.optimize_cycle, "model": V.model_words(fitted, effects, converter),
               "folder": str(folder)}
    return summary


def run(campaign: str | None = None, *, out: Path | None = None, study: str = "study_s7",
        cycles: Iterable[str] | None = None, draws: int | None = None, fitted: bool = True,
        params: Path | None = None, correlated: bool = True, gap: Path | None = None, workers: int = 2,
        warn: Warn = ignore, progress: Progress | None = None) -> dict:
    """``fmtvproc variants``: the ``campaign``'s variant study on its fitted parameters (``params``, default its
    params/) and the gap's accepted effects (``gap``, default the gap/ beside the parameters), into ``out``
    (default: the campaign's sim/, refused for other settings than the pipeline's). Returns the summary the
    command prints."""
    if workers < 1:
        raise UsageError(f"--workers must be at least 1, got {workers}", hint="give 1 or 2")
    if draws is not None and draws < 0:
        raise UsageError(f"--draws must be 0 or more, got {draws}", hint="give 0 to skip the band")
    paths = campaign_paths(campaign)
    folder = default_output(out, paths.stage_dir("sim"), changed_options(
        ("--study", study != "study_s7"), ("--cycle", bool(cycles)), ("--draws", draws is not None),
        ("--no-fitted", not fitted), ("--params", params is not None), ("--no-correlated", not correlated),
        ("--gap", gap is not None)))
    # the gap folder of the same build as the parameters: never another campaign's
    gap_dir = gap or (params.parent / "gap" if params else paths.stage_dir("gap"))
    return run_variants(folder=folder, params_dir=params or paths.stage_dir("params"), gap_dir=gap_dir, study=study,
                        cycles=cycles, draws=draws, fitted=fitted, correlated=correlated, workers=workers, warn=warn,
                        progress=progress)
