"""Write configs/fuel_maps/cat_c7_willans.toml: the default C7 fuel-rate map, a Willans-line model whose
efficiency is CALIBRATED to the study's own model result.

The study's own map (§4.4 Figure 12) is not recoverable: its Appendix 1 regression prints the N·Trq², N²·Trq and
N²·Trq² coefficients as 0.000000. This map is therefore a stated form:

    fuel_kgph = 3600 · (P_brake_kw + P_friction_kw) / (c · eta_ind(N) · LHV_kj_per_kg)
    P_kw = T_nm · N_rpm · π/30 / 1000
    eta_ind(N) = 0.46 − 0.03 · ((N − 1300)/1000)²    (assumed for a 2008 HD diesel)

with the friction torque of configs/engines/cat_c7.toml [friction] (linear in speed) and the LHV of
configs/fuels/df2.toml. The scale ``c`` is calibrated, not measured: it is chosen so that the study's baseline
model (configs/models/fmtv_allison_baseline.toml, dynamic, FTP-72) uses the study's GT-Drive result, 3921.26 g
(§6.4, 6.10 mi/gal). The uncalibrated form (c = 1, a minimum BSFC of 194 g/kWh) gave 3220 g: the study's model
had its measured map and whatever else its GT-Drive model carried, which ours lacks. The solvers' dynamics do not
depend on the fuel rate, so every run's fuel is proportional to 1/c: c is one simulation's fuel over 3921.26 g,
and every ratio between runs (the AMT gains) is the same for any c. The converter, the other assumed part, is
not calibrated: one figure cannot fix two parts, and the converter stage fits the curve from a campaign's launches.

Usage: ``python pipelines/make_fuel_map.py [OUT.toml]``; the output is deterministic.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from fmtvproc import config

ENGINE, FUEL, NAME = "cat_c7", "df2", "cat_c7_willans"
ETA_PEAK, ETA_CURVATURE, ETA_PEAK_SPEED_RPM, ETA_SPEED_SCALE_RPM = 0.46, 0.03, 1300.0, 1000.0  # assumed
#: what the efficiency scale is calibrated to: the study's baseline model over FTP-72 (§6.4), dynamic
CALIBRATION_MODEL, CALIBRATION_CYCLE, CALIBRATION_FUEL_G = "fmtv_allison_baseline", "ftp72", 3921.26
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


def calibration_fuel_g(grid_kgph: np.ndarray) -> float:
    """The calibration run's fuel [g]: the baseline model with this map grid, dynamic, over FTP-72."""
    from fmtvproc.config.cycle import load_cycle
    from fmtvproc.sim.model import load_sim_model
    from fmtvproc.sim.simulate import simulate_cycle

    model = load_sim_model(CALIBRATION_MODEL)
    p = model.params()
    if p.fuel_kgph.shape != grid_kgph.shape:
        raise SystemExit(f"{CALIBRATION_MODEL}'s fuel map is not on the grid {grid_kgph.shape} this script writes")
    p = p.with_(fuel_kgph=np.ascontiguousarray(grid_kgph, dtype=float))
    run = simulate_cycle(p, load_cycle(CALIBRATION_CYCLE), driver=model.driver, dt_s=model.time_step_s,
                         method="dynamic")
    return float(run.table["fuel_cum_g"].iloc[-1])


def calibration_scale(engine, fuel) -> float:
    """The efficiency scale c at which the calibration run uses ``CALIBRATION_FUEL_G``: its fuel at c = 1 over
    that figure (fuel is proportional to 1/c, module docstring)."""
    return calibration_fuel_g(_grid_kgph(engine, fuel)) / CALIBRATION_FUEL_G


def render(engine, fuel) -> str:
    """The TOML text of the map (deterministic: the same configs give the same bytes)."""
    scale = round(calibration_scale(engine, fuel), 6)
    grid = np.round(_grid_kgph(engine, fuel, scale), DECIMALS)
    got_g = calibration_fuel_g(grid)
    lhv = fuel.lower_heating_value_mj_per_kg
    formula = (f"fuel_kgph = 3600 (P_b + P_f) / (c eta_ind LHV) with P = T N pi/30 [kW], friction torque T_f(N) "
               f"of engines/{engine.name}.toml [friction] (linear in speed, held at its ends), eta_ind(N) = "
               f"{ETA_PEAK:g} - {ETA_CURVATURE:g} ((N - {ETA_PEAK_SPEED_RPM:g})/{ETA_SPEED_SCALE_RPM:g})^2, "
               f"c = {scale:.6f}, LHV = {lhv:g} MJ/kg (fuels/{fuel.name}.toml)")
    assumed = (f"Willans-line model, not the study's map (study Appendix 1 prints the N*Trq^2, N^2*Trq and "
               f"N^2*Trq^2 coefficients as 0.000000, so Figure 12 cannot be rebuilt): {formula}; the peak "
               f"indicated efficiency {ETA_PEAK:g} at {ETA_PEAK_SPEED_RPM:g} rpm and its fall-off "
               f"{ETA_CURVATURE:g} are assumed for a 2008 HD diesel; the scale c is CALIBRATED, not measured: "
               f"the study's baseline model ({CALIBRATION_MODEL}, dynamic, {CALIBRATION_CYCLE}) uses "
               f"{got_g:.1f} g with it, the study's GT-Drive model {CALIBRATION_FUEL_G:g} g (section 6.4); "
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
        f"#   study's GT-Drive result, {CALIBRATION_FUEL_G:g} g (section 6.4); it gives {got_g:.1f} g with this map",
        f"#   LHV = {lhv:g} MJ/kg (configs/fuels/{fuel.name}.toml)",
        "# Torques beyond the full-load curve are included: the simulator limits torque itself.",
        f'name = "{NAME}"',
        f'description = "{engine.description}: Willans-line fuel map (assumed form; efficiency calibrated to '
        f'{CALIBRATION_FUEL_G:g} g over FTP-72, study section 6.4)"',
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
    out.write_text(render(config.load_engine(ENGINE), config.load_fuel(FUEL)), encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
