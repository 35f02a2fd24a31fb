"""``fmtvproc economy``: fuel economy per drive-cycle test and the campaign's statistics (study §4.4); the work is
``fmtvproc.stages.economy``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from fmtvproc.cli.output import OPTIONS, emit, warn


def economy(
    inputs: Annotated[list[str] | None, typer.Argument(help="decoded tables (default build/<campaign>/decoded)")]
    = None,
    fuel: Annotated[str, typer.Option("--fuel", help="fuel config (density for L <-> g and mi/gal)")] = "df2",
    out: Annotated[Path | None, typer.Option("--out", help="params folder (default build/<campaign>/params)")]
    = None,
):
    """Fuel [g] from the meter and the ECU, distance and mi/gal per drive-cycle test; mean, std (n - 1), COV,
    Grubbs' outlier test and the statistics without the most extreme test (study §4.4)."""
    from fmtvproc.stages import economy as S

    res = S.run(OPTIONS.campaign, inputs, out=out, fuel=fuel, warn=warn)
    emit(S.summary(res), _lines(res))


def _lines(res) -> list[str]:
    """What ``fmtvproc economy`` prints of the stage's result."""
    lines = ["test           fuel [g] (meter / ECU)   distance [km]   mi/gal"]
    for r in res.table.itertuples():
        meter, ecu = getattr(r, "fuel_meter_g", float("nan")), getattr(r, "fuel_ecu_g", float("nan"))
        lines.append(f"{r.test:12s} {meter:9.1f} / {ecu:7.1f}   {r.distance_km:10.3f}   {r.fuel_economy_mpg:6.3f}")
    a, g = res.summary["all"], res.summary["grubbs"]
    lines.append(f"campaign: mean {a['mean_mpg']:.2f} mi/gal, std {a['std_mpg']:.3f}, COV {a['cov_pct']:.2f} % "
                 f"(n = {a['n']}; min {a['min_mpg']:.2f}, max {a['max_mpg']:.2f})")
    if g["index"] is not None:
        w = res.summary["without_most_extreme"]
        lines.append(f"Grubbs (two-sided, alpha {g['alpha']}): G = {g['statistic']:.2f} for {g['test']}, critical "
                     f"{g['critical']:.2f}: {'OUTLIER' if g['outlier'] else 'not an outlier'}; without it mean "
                     f"{w['mean_mpg']:.2f}, std {w['std_mpg']:.3f}, COV {w['cov_pct']:.2f} %")
    lines.append(f"table: {res.written['fuel_economy']}")
    lines.append(f"figure: {res.written['figure']}")
    return lines
