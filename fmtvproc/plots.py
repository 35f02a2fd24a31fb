"""Figures (PNG, matplotlib without a screen). An edge module: it draws what the computation returned."""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def _save(fig, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=110, metadata={"Software": None})
    plt.close(fig)
    tmp.replace(path)
    return path


def shift_histograms(analysis, path: Path) -> Path:
    """One histogram of vehicle speed per gear pair with its mean (study Figures 13/14)."""
    groups = list(analysis.events.groupby(["direction", "from_gear", "to_gear"], sort=True))
    cols = 5
    rows = max(1, math.ceil(len(groups) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.6 * rows), squeeze=False)
    for ax in axes.flat[len(groups):]:
        ax.axis("off")
    for ax, ((direction, a, b), g) in zip(axes.flat, groups, strict=False):
        ax.hist(g["speed_kph"], bins=15, color="tab:blue" if direction == "up" else "tab:orange")
        ax.axvline(g["speed_kph"].mean(), color="k", lw=1)
        ax.set_title(f"{'US' if direction == 'up' else 'DS'}_{a}-{b}: {g['speed_kph'].mean():.2f} km/h (n={len(g)})",
                     fontsize=8)
        ax.set_xlabel("vehicle speed [km/h]", fontsize=7)
        ax.tick_params(labelsize=7)
    fig.tight_layout()
    return _save(fig, path)


def shift_schedule(table, path: Path) -> Path:
    """The extracted schedule: shift speed per gear pair, up and down (study Figure 28)."""
    fig, ax = plt.subplots(figsize=(6, 4))
    for direction, marker in (("up", "^"), ("down", "v")):
        t = table[table["direction"] == direction]
        gears = t["from_gear"] if direction == "up" else t["to_gear"]
        ax.errorbar(t["speed_kph"], gears + (0.5 if direction == "up" else 0.5), xerr=t["std_kph"], fmt=marker,
                    label=f"{direction}shift", capsize=3)
    ax.set_xlabel("vehicle speed [km/h]")
    ax.set_ylabel("gear pair (lower gear + 0.5)")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    return _save(fig, path)


def gear_comparison(time_s, speed_kph, measured, simulated, title: str, path: Path) -> Path:
    """Measured against simulated gear position over a cycle, with the speed trace (study Figure 29)."""
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(10, 5), sharex=True)
    ax1.plot(time_s, speed_kph, lw=0.8)
    ax1.set_ylabel("speed [km/h]")
    ax1.set_title(title, fontsize=9)
    ax2.step(time_s, measured, where="post", lw=1.0, label="measured")
    ax2.step(time_s, simulated, where="post", lw=0.8, ls="--", label="simulated")
    ax2.set_ylabel("gear")
    ax2.set_xlabel("time [s]")
    ax2.legend(fontsize=8)
    fig.tight_layout()
    return _save(fig, path)


def bsfc_residuals(fit, path: Path) -> Path:
    """The four residual plots of the fuel-rate regression (study Appendix 1): normal probability, versus fitted,
    histogram, versus order."""
    from scipy import stats

    r, f = fit.residuals_kgph, fit.fitted_kgph
    fig, axes = plt.subplots(2, 2, figsize=(10, 7))
    (osm, osr), _ = stats.probplot(r, dist="norm")
    axes[0, 0].plot(osr, osm, ".", ms=1)
    axes[0, 0].set_xlabel("residual [kg/h]")
    axes[0, 0].set_ylabel("normal quantile")
    axes[0, 0].set_title("normal probability plot", fontsize=9)
    axes[0, 1].plot(f, r, ".", ms=1, alpha=0.4)
    axes[0, 1].axhline(0, color="k", lw=0.8)
    axes[0, 1].set_xlabel("fitted fuel rate [kg/h]")
    axes[0, 1].set_ylabel("residual [kg/h]")
    axes[0, 1].set_title("versus fits", fontsize=9)
    axes[1, 0].hist(r, bins=60)
    axes[1, 0].set_xlabel("residual [kg/h]")
    axes[1, 0].set_title("histogram", fontsize=9)
    axes[1, 1].plot(r, lw=0.3)
    axes[1, 1].set_xlabel("observation order")
    axes[1, 1].set_ylabel("residual [kg/h]")
    axes[1, 1].set_title("versus order", fontsize=9)
    fig.suptitle(f"fuel rate regression: S = {fit.s_kgph:.3f} kg/h, R² = {100 * fit.r_squared:.1f} %, "
                 f"adj. {100 * fit.r_squared_adj:.1f} %", fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def bsfc_map(table, path: Path, points=None) -> Path:
    """BSFC [g/kWh] contours over speed x torque (study Figure 12), extrapolated/idle cells hatched, the
    filtered points dotted."""
    import numpy as np

    s = np.unique(table["engine_speed_rpm"].to_numpy())
    q = np.unique(table["engine_torque_nm"].to_numpy())
    t = table.sort_values(["engine_speed_rpm", "engine_torque_nm"])
    bsfc = t["bsfc_gpkwh"].to_numpy().reshape(s.size, q.size)
    cell = t["cell"].to_numpy().reshape(s.size, q.size)
    fig, ax = plt.subplots(figsize=(8, 5.5))
    levels = [190, 195, 200, 205, 210, 215, 220, 230, 240, 260, 280, 300, 350, 400, 500]
    cs = ax.contour(s, q, np.clip(bsfc, 0, 600).T, levels=levels, cmap="viridis", linewidths=0.9)
    ax.clabel(cs, fontsize=7, fmt="%g")
    ax.contourf(s, q, (cell != "fitted").T.astype(float), levels=[0.5, 1.5], colors="none", hatches=["///"])
    if points is not None:
        ax.plot(points["engine_speed_rpm"], points["engine_torque_nm"], ",", color="0.6")
    ax.set_xlabel("engine speed [rpm]")
    ax.set_ylabel("brake torque [N·m]")
    ax.set_title("BSFC [g/kWh] from drive-cycle data (hatched: outside the fitted region)", fontsize=9)
    fig.tight_layout()
    return _save(fig, path)
