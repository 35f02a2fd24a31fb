"""``fmtvproc fdr``: N/V and the final drive ratio for a target engine speed at top speed (study §7.3)."""

from __future__ import annotations

from typing import Annotated

import typer

from fmtvproc import config as cfg
from fmtvproc import fdr as model
from fmtvproc.cli.output import emit

#: the first-gear comparison of study §7.3: the baseline Allison, the Eaton, and the ZF with both ratio sets
DEFAULT_TRANSMISSIONS = ("allison_3700sp", "eaton_ultrashift_plus_10", "zf_astronic_12_fig6", "zf_astronic_12_implied")
_ZF_FIG6, _ZF_IMPLIED = "zf_astronic_12_fig6", "zf_astronic_12_implied"


def _zf_note(rows) -> str | None:
    """One line on the two ZF ratio sets (docs/transmission_ratios.md, finding 1), if both are in the table."""
    by_name = {r.transmission: r for r in rows}
    if _ZF_FIG6 not in by_name or _ZF_IMPLIED not in by_name:
        return None
    fig6, implied = by_name[_ZF_FIG6], by_name[_ZF_IMPLIED]
    return (f"note: the study's ZF first-gear N/V of 258 needs the direct-drive first gear {implied.gear_ratio:.3f} "
            f"implied by Figures 39/48 (N/V {implied.nv_rpm_per_kph:.1f}); Figure 6's {fig6.gear_ratio:.3f} gives "
            f"{fig6.nv_rpm_per_kph:.1f} (docs/transmission_ratios.md)")


def fdr(
    vehicle: Annotated[str, typer.Option("--vehicle", help="vehicle config name or .toml path")] = "fmtv_m1078_a1r",
    engine_speed_rpm: Annotated[float, typer.Option("--engine-speed-rpm", help="engine speed at max vehicle speed, "
                                                    "in rpm")] = model.STUDY_ENGINE_SPEED_RPM,
    max_speed_kph: Annotated[float | None, typer.Option("--max-speed-kph", help="max vehicle speed in km/h "
                                                        "(default: the vehicle's max_speed_kph)")] = None,
    last_gear_ratio: Annotated[float, typer.Option("--last-gear-ratio", help="top-gear ratio the final drive is "
                                                   "sized for")] = model.STUDY_LAST_GEAR_RATIO,
    revised_axle_ratio: Annotated[float, typer.Option("--revised-axle-ratio", help="overall axle ratio the AMTs' "
                                                      "first gear is judged at")] = model.STUDY_REVISED_AXLE_RATIO,
    transmissions: Annotated[list[str] | None, typer.Option(
        "--transmission", help="transmission for the first-gear table (repeatable); the vehicle's own one is taken "
                               "at its own axle ratio, the others at the revised one")] = None,
):
    """N/V, the final drive ratio that gives it in the last gear, and first-gear N/V per transmission (study §7.3)."""
    truck = cfg.load_vehicle(vehicle)
    names = transmissions or list(DEFAULT_TRANSMISSIONS)
    loaded = [cfg.load_transmission(name) for name in names]
    pairs = [(t, truck.axle_ratio_overall if t.name == truck.transmission else revised_axle_ratio) for t in loaded]
    r = model.final_drive_study(truck, pairs, engine_speed_rpm=engine_speed_rpm, max_speed_kph=max_speed_kph,
                                last_gear_ratio=last_gear_ratio, revised_axle_ratio=revised_axle_ratio)
    note = _zf_note(r.first_gear)
    lines = [
        f"{r.vehicle}: N/V = {r.engine_speed_rpm:g} rpm / {r.max_speed_kph:g} km/h = {r.nv_rpm_per_kph:.3f} "
        "rpm per km/h",
        f"final drive for N/V in last gear {r.last_gear_ratio:g} (x {r.transfer_case_ratio:g} x "
        f"{r.rear_transfer_case_ratio:g}, R_R {r.rolling_radius_m * 1000:g} mm): {r.final_drive_ratio:.3f}",
        f"GT-Drive final drive (x rear transfer case {r.rear_transfer_case_ratio:g}): "
        f"{r.gt_drive_final_drive_ratio:.3f} ({round(r.final_drive_ratio, 3) * r.rear_transfer_case_ratio:.3f} "
        f"from the rounded {r.final_drive_ratio:.3f}, as the study prints it)",
        "",
        f"{'transmission':<26} {'gear 1':<7} {'ratio':>7} {'axle':>6} {'N/V':>7}",
    ]
    lines += [f"{g.transmission:<26} {g.gear_label:<7} {g.gear_ratio:>7.3f} {g.axle_ratio:>6.3f} "
              f"{g.nv_rpm_per_kph:>7.1f}" for g in r.first_gear]
    if note:
        lines.append(note)
    emit({**r.as_dict(), "note": note}, lines)
