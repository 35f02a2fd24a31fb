"""Write configs/fuel_maps/cat_c7_willans.toml: the default C7 fuel-rate map, a Willans-line model whose
efficiency is CALIBRATED to the study's own model result.

The study's own map (§4.4 Figure 12) is not recoverable: its Appendix 1 regression prints the N·Trq², N²·Trq and
N²·Trq² coefficients as 0.000000. This map is therefore a stated form:

    fuel_kgph = 3600 · (P_brake_kw + P_friction_kw) / (c · eta_ind(N) · LHV_kj_per_kg)
    P_kw = T_nm · N_rpm · π/30 / 1000
    eta_ind(N) = 0.46 − 0.03 · ((N − 1300)/1000)²    (assumed for a 2008 HD diesel)

with the friction torque of configs/engines/cat_c7.toml [friction] (linear in speed) and the LHV of
configs/fuels/df2.toml. The scale ``c`` is calibrated, not measured: it is chosen so that the study's baseline
model (the model configs/report/study_tables.toml pairs with the study's correlation variant: fmtv_allison_baseline,
dynamic, FTP-72) uses the study's GT-Drive result as the variant config enters it (3921.26 g, §6.4, 6.10 mi/gal).
The uncalibrated form (c = 1, a minimum BSFC of 194 g/kWh) gave 3220 g: the study's model had its measured map and
whatever else its GT-Drive model carried, which ours lacks. The solvers' dynamics do not depend on the fuel rate,
so every run's fuel is proportional to 1/c: c is one simulation's fuel over that figure, and every ratio between
runs (the AMT gains) is the same for any c. The calibration run takes the grid being written, never the map file
it replaces. The converter, the other assumed part, is not calibrated: one figure cannot fix two parts, and the
converter stage fits the curve from a campaign's launches.

Usage: ``python pipelines/make_fuel_map.py [OUT.toml]``; the output is deterministic.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType

import numpy as np

from fmtvproc import config
from fmtvproc.errors import ConfigError

ENGINE, FUEL, NAME = "cat_c7", "df2", "cat_c7_willans"
ETA_PEAK, ETA_CURVATURE, ETA_PEAK_SPEED_RPM, ETA_SPEED_SCALE_RPM = 0.46, 0.03, 1300.0, 1000.0  # assumed
SPEED_RPM = np.arange(600.0, 2600.0 + 1, 100.0)
TORQUE_NM = np.arange(0.0, 1300.0 + 1, 50.0)
DECIMALS = 3


def eta_indicated(speed_rpm):
    """Indicated efficiency [-] at engine speed [rpm] before the calibration: 0.46 − 0.03·((N − 1300)/1000)²
    (assumed)."""
    x = (np.asarray(speed_rpm, dtype=float) - ETA_PEAK_SPEED_RPM) / ETA_SPEED_SCALE_RPM
    return ETA_PEAK - ETA_CURVATURE * x**2


def willans_fuel_kgph(speed_rpm, torque_nm, engine, fuel, scale: float = 1.0):
    """Fuel rate [kg/h] at engine speed [rpm] and brake torque [N·m]: (brake + friction power) /
    (scale · eta_ind · LHV)."""
    speed = np.asarray(speed_rpm, dtype=float)
    power_kw = (np.asarray(torque_nm, dtype=float) + engine.friction_torque_at(speed)) * speed * np.pi / 30.0 / 1e3
    return 3600.0 * power_kw / (scale * eta_indicated(speed) * fuel.lower_heating_value_mj_per_kg * 1e3)


def _grid_kgph(engine, fuel, scale: float = 1.0) -> np.ndarray:
    n, t = np.meshgrid(SPEED_RPM, TORQUE_NM, indexing="ij")
    return willans_fuel_kgph(n, t, engine, fuel, scale)


@dataclass(frozen=True)
class Calibration:
    """What the efficiency scale is calibrated to: a model over a cycle (dynamic) and the study's fuel [g] for it,
    as configs/report/study_tables.toml pairs them (its correlation variant: the study's baseline model, §6.4)."""

    model: str
    cycle: str
    fuel_g: float


def calibration_target() -> Calibration:
    from fmtvproc.config.report import load_study_tables

    study = load_study_tables()
    pairs = [(m, c) for (m, c), v in study.simulations.items() if v == study.correlation_variant]
    if len(pairs) != 1:
        raise SystemExit(f"study_tables pairs {len(pairs)} model runs with the correlation variant "
                         f"{study.correlation_variant}; the calibration needs exactly one")
    (model, cycle), = pairs
    return Calibration(model, cycle, float(study.values[f"variants.{study.correlation_variant}.fuel_g"].value))


def calibration_fuel_g(grid_kgph: np.ndarray, target: Calibration) -> float:
    """The calibration run's fuel [g]: the target's model with this map grid in place of the map file (which
    this script is rewriting, so it is never read), dynamic, over the target's cycle."""
    from fmtvproc.config.cycle import load_cycle
    from fmtvproc.config.fuel_map import FuelMap
    from fmtvproc.sim.model import load_sim_model
    from fmtvproc.sim.simulate import simulate_columns

    grid = FuelMap(name=NAME, description="being written", speed_rpm=SPEED_RPM, torque_nm=TORQUE_NM,
                   fuel_kgph=np.asarray(grid_kgph, dtype=float), provenance=MappingProxyType({}),
                   path=Path(f"{NAME}.toml"))
    model = load_sim_model(target.model, fuel_map=grid)
    run = simulate_columns(model.params(), load_cycle(target.cycle), driver=model.driver, dt_s=model.time_step_s,
                           method="dynamic")
    return float(run["fuel_cum_g"][-1])


def calibration_scale(engine, fuel, target: Calibration) -> float:
    """The efficiency scale c at which the calibration run uses the target's fuel: its fuel at c = 1 over that
    figure (fuel is proportional to 1/c, module docstring)."""
    return calibration_fuel_g(_grid_kgph(engine, fuel), target) / target.fuel_g


def render(engine, fuel) -> str:
    """The TOML text of the map (deterministic: the same configs give the same bytes)."""
    target = calibration_target()
    scale = round(calibration_scale(engine, fuel, target), 6)
    grid = np.round(_grid_kgph(engine, fuel, scale), DECIMALS)
    got_g = calibration_fuel_g(grid, target)
    lhv = fuel.lower_heating_value_mj_per_kg
    formula = (f"fuel_kgph = 3600 (P_b + P_f) / (c eta_ind LHV) with P = T N pi/30 [kW], friction torque T_f(N) "
               f"of engines/{engine.name}.toml [friction] (linear in speed, held at its ends), eta_ind(N) = "
               f"{ETA_PEAK:g} - {ETA_CURVATURE:g} ((N - {ETA_PEAK_SPEED_RPM:g})/{ETA_SPEED_SCALE_RPM:g})^2, "
               f"c = {scale:.6f}, LHV = {lhv:g} MJ/kg (fuels/{fuel.name}.toml)")
    assumed = (f"Willans-line model, not the study's map (study Appendix 1 prints the N*Trq^2, N^2*Trq and "
               f"N^2*Trq^2 coefficients as 0.000000, so Figure 12 cannot be rebuilt): {formula}; the peak "
               f"indicated efficiency {ETA_PEAK:g} at {ETA_PEAK_SPEED_RPM:g} rpm and its fall-off "
               f"{ETA_CURVATURE:g} are assumed for a 2008 HD diesel; the scale c is CALIBRATED, not measured: "
               f"the study's baseline model ({target.model}, dynamic, {target.cycle}) uses "
               f"{got_g:.1f} g with it, the study's GT-Drive model {target.fuel_g:g} g (section 6.4); "
               f"rounded to 0.001 kg/h; written by pipelines/make_fuel_map.py")
    width = max(len(f"{v:.{DECIMALS}f}") for v in grid.ravel())
    rows = [f"  [{', '.join(f'{v:{width}.{DECIMALS}f}' for v in row)}],  # {s:.0f} rpm"
            for s, row in zip(SPEED_RPM, grid, strict=True)]
    lines = [
        f"# Fuel-rate map of the {engine.description}, ASSUMED in form and CALIBRATED in efficiency: written by",
        "# pipelines/make_fuel_map.py, do not edit.",
        "# The study's map (§4.4 Figure 12) is not recoverable from its printed Appendix 1 regression. Willans line:",
        "#   fuel_kgph = 3600 (P_b + P_f) / (c eta_ind(N) LHV),  P = T N pi/30 / 1000 [kW]",
        f"#   P_f from the friction torque of configs/engines/{engine.name}.toml [friction], linear in speed",
        f"#   eta_ind(N) = {ETA_PEAK:g} - {ETA_CURVATURE:g} ((N - {ETA_PEAK_SPEED_RPM:g})/{ETA_SPEED_SCALE_RPM:g})^2"
        "  (assumed)",
        f"#   c = {scale:.6f}: CALIBRATED (not measured) so that the study's baseline model over FTP-72 uses the",
        f"#   study's GT-Drive result, {target.fuel_g:g} g (section 6.4); it gives {got_g:.1f} g with this map",
        f"#   LHV = {lhv:g} MJ/kg (configs/fuels/{fuel.name}.toml)",
        "# Torques beyond the full-load curve are included: the simulator limits torque itself.",
        f'name = "{NAME}"',
        f'description = "{engine.description}: Willans-line fuel map (assumed form; efficiency calibrated to '
        f'{target.fuel_g:g} g over FTP-72, study section 6.4)"',
        "",
        "[grid]",
        f'assumed = "{assumed}"',
        f"speed_rpm = [{', '.join(f'{v:.0f}' for v in SPEED_RPM)}]",
        f"torque_nm = [{', '.join(f'{v:.0f}' for v in TORQUE_NM)}]",
        "# fuel rate [kg/h], one row per speed_rpm, one column per torque_nm",
        "fuel_kgph = [",
        *rows,
        "]",
    ]
    return "\n".join(lines) + "\n"


def main(argv: list[str]) -> int:
    out = Path(argv[0]) if argv else config.configs_root() / "fuel_maps" / f"{NAME}.toml"
    out.parent.mkdir(parents=True, exist_ok=True)
    try:
        text = render(config.load_engine(ENGINE), config.load_fuel(FUEL))
    except ConfigError as exc:  # a config the calibration reads is wrong: its one-line message, no traceback
        raise SystemExit(str(exc)) from None
    out.write_text(text, encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
