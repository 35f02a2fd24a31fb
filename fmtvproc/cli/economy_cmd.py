"""``fmtvproc economy``: fuel used, distance and fuel economy per test, campaign statistics and the outlier test."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from fmtvproc import artifacts, plots
from fmtvproc.cli.inputs import stage_inputs
from fmtvproc.cli.output import OPTIONS, FileErrors, emit
from fmtvproc.config import load_fuel
from fmtvproc.economy import campaign_economy, economy_of_test
from fmtvproc.errors import FmtvprocError
from fmtvproc.paths import campaign_paths


def economy(
    inputs: Annotated[list[str] | None, typer.Argument(help="decoded tables (default build/<campaign>/decoded)")]
    = None,
    fuel: Annotated[str, typer.Option("--fuel", help="fuel config (density for L <-> g and mi/gal)")] = "df2",
    out: Annotated[Path | None, typer.Option("--out", help="params folder (default build/<campaign>/params)")]
    = None,
):
    """Fuel [g] from the meter and the ECU, distance and mi/gal per drive-cycle test; mean, std (n - 1), COV,
    Grubbs' outlier test and the statistics without the most extreme test (study §4.4)."""
    paths = campaign_paths(OPTIONS.campaign)
    given = stage_inputs(inputs, paths)
    folder = given.output(out, "params")
    fuel_cfg = load_fuel(fuel)
    rows, used, configs, skipped = [], [], [], FileErrors()
    for f in given.files:
        try:
            art = artifacts.read_table(f, schema="decoded")
            if art.config.get("kind", "drive_cycle") != "drive_cycle":
                continue
            rows.append(economy_of_test(art.table, fuel_cfg, test_id=art.config.get("test", f.stem), path=f))
            used.append(f)
            configs.append(art.config)
        except FmtvprocError as exc:  # one bad file does not stop the others
            skipped.add(exc)
    skipped.report(used)
    campaign = given.campaign(configs, used, folder)
    table, summary = campaign_economy(rows)
    # the figure before the table: make's target is the table, so a step stopped in between is redone
    figure = plots.fuel_economy_tests(table, summary, folder / "fuel_economy.png")
    target = artifacts.write_table(table, folder / "fuel_economy.parquet",
                                   schema="fuel_economy/1", sources=artifacts.source_entries(used),
                                   config={"fuel": fuel_cfg.name, "density_kg_per_l": fuel_cfg.density_kg_per_l},
                                   meta=summary, keys={"campaign": campaign})
    lines = ["test           fuel [g] (meter / ECU)   distance [km]   mi/gal"]
    for r in table.itertuples():
        meter, ecu = getattr(r, "fuel_meter_g", float("nan")), getattr(r, "fuel_ecu_g", float("nan"))
        lines.append(f"{r.test:12s} {meter:9.1f} / {ecu:7.1f}   {r.distance_km:10.3f}   {r.fuel_economy_mpg:6.3f}")
    a, g = summary["all"], summary["grubbs"]
    lines.append(f"campaign: mean {a['mean_mpg']:.2f} mi/gal, std {a['std_mpg']:.3f}, COV {a['cov_pct']:.2f} % "
                 f"(n = {a['n']}; min {a['min_mpg']:.2f}, max {a['max_mpg']:.2f})")
    if g["index"] is not None:
        w = summary["without_most_extreme"]
        lines.append(f"Grubbs (two-sided, alpha {g['alpha']}): G = {g['statistic']:.2f} for {g['test']}, critical "
                     f"{g['critical']:.2f}: {'OUTLIER' if g['outlier'] else 'not an outlier'}; without it mean "
                     f"{w['mean_mpg']:.2f}, std {w['std_mpg']:.3f}, COV {w['cov_pct']:.2f} %")
    lines.append(f"table: {target}")
    lines.append(f"figure: {figure}")
    emit({"tests": table.to_dict(orient="records"), **summary, "artifact": str(target), "figure": str(figure)},
         lines)
