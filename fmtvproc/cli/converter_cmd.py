"""``fmtvproc converter``: the torque converter and the driveline from the drive-cycle tests (study §5.2.2,
Figure 20); the work is ``fmtvproc.stages.converter``."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated

import typer

from fmtvproc.cli.output import OPTIONS, emit, warn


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
    from fmtvproc.stages import converter as S

    stage = S.run(OPTIONS.campaign, inputs, out=out, tests=test, roadload=roadload, warn=warn)
    emit(S.summary(stage), _lines(stage.result, stage.written["converter"], stage.written["driveline"]))


def _lines(r, target: Path, drive: Path) -> list[str]:
    """What ``fmtvproc converter`` prints of the stage's result."""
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
