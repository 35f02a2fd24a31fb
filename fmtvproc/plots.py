"""Figures (PNG, matplotlib without a screen). An edge module: it draws what the computation returned."""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

from fmtvproc.atomic import atomic_write
from fmtvproc.constants import KPH_PER_MPS

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def _save(fig, path: Path) -> Path:
    """Write the figure atomically (a unique temporary name beside it, then renamed); a folder that cannot be
    written is an ArtifactError naming the file, never a traceback or a half-written PNG."""
    try:
        return atomic_write(Path(path), lambda fh: fig.savefig(fh, format="png", dpi=110, metadata={"Software": None}),
                            make_parents=True)
    finally:
        plt.close(fig)


def _finish(fig, ax, title: str, path: Path) -> Path:
    """Title, legend and grid of a one-axis line figure, then save it."""
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return _save(fig, path)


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


def shift_schedule(table, path: Path, reference=None) -> Path:
    """The extracted schedule as a shift map (study Figure 28): the gear held against vehicle speed, a staircase
    up through the upshift speeds and one down through the downshift speeds, each speed with its spread (± SD)
    and count; ``reference`` = (label, up_kph, down_kph) in the simulator's form (index = gear shifted out of - 1,
    inf / -inf: no shift), the configs' schedule drawn beside it."""
    import numpy as np

    fig, ax = plt.subplots(figsize=(9, 4.8))
    up = table[table["direction"] == "up"].sort_values("from_gear")
    down = table[table["direction"] == "down"].sort_values("to_gear")

    def stairs(speeds, low_gears, **kw):
        """A vertical step at each speed from the lower gear of its pair to the next, joined where the pairs
        follow each other (a skipped pair breaks the line)."""
        xs, ys = [], []
        for i, (v, g) in enumerate(zip(speeds, low_gears, strict=True)):
            if i and g != low_gears[i - 1] + 1:
                xs.append(np.nan)
                ys.append(np.nan)
            xs += [v, v]
            ys += [g, g + 1]
        if xs:
            ax.plot(xs, ys, **kw)

    stairs(up["speed_kph"].to_numpy(float), up["from_gear"].to_numpy(), color="tab:blue", lw=1.6,
           label="upshift (this campaign)")
    stairs(down["speed_kph"].to_numpy(float), down["to_gear"].to_numpy(), color="tab:orange", lw=1.6,
           label="downshift (this campaign)")
    for t, colour, side in ((up, "tab:blue", 1), (down, "tab:orange", -1)):
        mid = (t["from_gear"] + t["to_gear"]) / 2.0
        ax.errorbar(t["speed_kph"], mid, xerr=t["std_kph"], fmt="o", ms=3, color=colour, capsize=3, lw=0.8)
        for v, y, n in zip(t["speed_kph"], mid, t["count"], strict=True):
            ax.annotate(f"{v:.1f} (n={n})", (v, y), xytext=(6 * side, 0), textcoords="offset points", fontsize=7,
                        ha="left" if side > 0 else "right", va="center", color=colour)
    if reference is not None:
        label, ref_up, ref_down = reference
        g = np.arange(1, len(ref_up) + 1)
        k = np.isfinite(ref_up)
        stairs(np.asarray(ref_up)[k], g[k], color="tab:blue", lw=0.9, ls="--", label=f"upshift ({label})")
        k = np.isfinite(ref_down)
        stairs(np.asarray(ref_down)[k], g[k] - 1, color="tab:orange", lw=0.9, ls="--", label=f"downshift ({label})")
    ax.set_xlabel("vehicle speed [km/h]")
    ax.set_ylabel("gear")
    ax.yaxis.get_major_locator().set_params(integer=True)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    ax.set_title("shift map: the gear shifted into at each speed (mean ± SD of the requested shifts)", fontsize=9)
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
    fig.suptitle(f"fuel rate regression: S = {fit.s_kgph:.3f} kg/h, R² = {100 * fit.r_squared:.2f} %, "
                 f"adj. {100 * fit.r_squared_adj:.2f} %", fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def bsfc_map(table, path: Path, points=None) -> Path:
    """BSFC [g/kWh] contours over speed x torque (study Figure 12), extrapolated cells hatched ///, idle and
    overrun cells dotted, the filtered points in grey."""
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
    from matplotlib.patches import Patch

    ax.contourf(s, q, (cell == "extrapolated").T.astype(float), levels=[0.5, 1.5], colors="none", hatches=["///"])
    ax.contourf(s, q, np.isin(cell, ("idle", "overrun")).T.astype(float), levels=[0.5, 1.5], colors="none",
                hatches=["..."])
    if points is not None:
        ax.plot(points["engine_speed_rpm"], points["engine_torque_nm"], ",", color="0.6")
    ax.legend(handles=[Patch(facecolor="none", hatch="///", label="extrapolated (Willans line / in speed)"),
                       Patch(facecolor="none", hatch="...", label="idle / overrun (low-torque model)")],
              fontsize=7, loc="upper left")
    ax.set_xlabel("engine speed [rpm]")
    ax.set_ylabel("brake torque [N·m]")
    ax.set_title("BSFC [g/kWh] from drive-cycle data (hatched: outside the fitted region)", fontsize=9)
    fig.tight_layout()
    return _save(fig, path)


def _panels(n: int):
    """A grid of small multiples for ``n`` panels, five a row, on shared axes: (figure, axes)."""
    cols = min(5, max(n, 1))
    rows = max(1, math.ceil(n / cols))
    return plt.subplots(rows, cols, figsize=(2.3 * cols + 0.6, 2.0 * rows + 0.9), sharex=True, sharey=True,
                        squeeze=False)


def _finish_panels(fig, axes, n: int, xlabel: str, ylabel: str, legend: list[tuple], title: str,
                   path: Path) -> Path:
    """Hide the unused panels, label the outer axes, one legend under the grid (``legend``: (label, line
    keywords) pairs), the title, then save."""
    for ax in list(axes.flat)[n:]:
        ax.set_visible(False)
    for ax in axes[-1]:
        ax.set_xlabel(xlabel, fontsize=7)
    for ax in axes[:, 0]:
        ax.set_ylabel(ylabel, fontsize=7)
    fig.legend([plt.Line2D([], [], **kw) for _, kw in legend], [label for label, _ in legend], loc="lower center",
               ncol=len(legend), fontsize=7, frameon=False)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout(rect=(0, 0.06, 1, 0.97))
    return _save(fig, path)


def coastdown_runs(res, day: str, path: Path) -> Path:
    """Study Appendix 3 as small multiples: one panel per run of a day, its drag against speed — the measured
    M_e · deceleration (grey where analysed, red where filtered out) and the fit's mechanical, aerodynamic and
    gravitational parts and total (the run's own fit where it has one, else the selected pooled fit), on shared
    axes so the runs compare at a glance."""
    from fmtvproc.coastdown.check import drag_n
    from fmtvproc.coastdown.fit import aero_density_kg_m3

    runs = [r for r in res.prepared if r.source.day == day and r.source.name in res.run_fits
            and not res.run_fits[r.source.name].refused]
    fig, axes = _panels(len(runs))
    cond = res.conditions[day]
    rho = aero_density_kg_m3(cond, res.settings)
    for ax, run in zip(axes.flat, runs, strict=False):
        f = res.run_fits[run.source.name]
        mech, aero, grav = drag_n(f, cond, res.vehicle, rho, run.speed_kph / KPH_PER_MPS,
                                  run.rel_wind_kph / KPH_PER_MPS, run.yaw_deg, run.grade_pct)
        measured = res.vehicle.effective_mass_kg * run.decel_mps2
        ok = run.valid
        ax.plot(run.speed_kph[ok], measured[ok], ".", color="0.6", ms=1.2)
        ax.plot(run.speed_kph[~ok], measured[~ok], ".", color="tab:red", ms=1.2)
        ax.plot(run.speed_kph, mech + aero + grav, color="k", lw=1.0)
        ax.plot(run.speed_kph, mech, color="tab:green", lw=0.8)
        ax.plot(run.speed_kph, aero, color="tab:blue", lw=0.8)
        ax.plot(run.speed_kph, grav, color="tab:brown", lw=0.8)
        ax.set_title(f"run {run.source.run}: {int(ok.sum())} of {run.counts['samples']} points", fontsize=7)
        ax.tick_params(labelsize=6)
        ax.grid(alpha=0.3)
    if runs:
        axes.flat[0].invert_xaxis()  # shared: a coast runs from high speed to low
    dots = {"marker": ".", "ls": "", "ms": 4}
    return _finish_panels(fig, axes, len(runs), "vehicle speed [km/h]", "drag [N]",
                          [("M_e · deceleration, analysed", {"color": "0.6", **dots}),
                           ("filtered out", {"color": "tab:red", **dots}), ("fit: total", {"color": "k", "lw": 1.0}),
                           ("mechanical", {"color": "tab:green", "lw": 0.8}),
                           ("aerodynamic", {"color": "tab:blue", "lw": 0.8}),
                           ("gravitational", {"color": "tab:brown", "lw": 0.8})],
                          f"{day}: coast-down runs, drag against speed ({len(runs)} runs with their own fit)", path)


def coastdown_check(traces: list[dict], day: str, path: Path) -> Path:
    """Study Figures 26/27 for every run of a day, a panel each: the measured speed against time, the run
    re-simulated at its own conditions with the fitted road load, and the still-air coast at standard
    conditions; the check's window marked, with the times the check compares."""
    fig, axes = _panels(len(traces))
    for ax, tr in zip(axes.flat, traces, strict=False):
        ax.plot(tr["time_s"], tr["speed_kph"], color="k", lw=1.0)
        ax.plot(tr["analytical_time_s"], tr["analytical_kph"], color="tab:blue", lw=0.8, ls="--")
        ax.plot(tr["still_air_time_s"], tr["still_air_kph"], color="tab:orange", lw=0.8, ls=":")
        for v in tr["window_kph"]:
            ax.axhline(v, color="0.7", lw=0.5)
        ax.set_title(f"run {tr['run']}: {tr['experimental_s']:.1f} s measured, {tr['analytical_s']:.1f} s "
                     "analytical", fontsize=6.5)
        ax.tick_params(labelsize=6)
        ax.grid(alpha=0.3)
    return _finish_panels(fig, axes, len(traces), "time [s]", "vehicle speed [km/h]",
                          [("measured", {"color": "k", "lw": 1.0}),
                           ("analytical, the run's own conditions (the fit)", {"color": "tab:blue", "lw": 0.8,
                                                                              "ls": "--"}),
                           ("still air, standard conditions", {"color": "tab:orange", "lw": 0.8, "ls": ":"}),
                           ("the check's window", {"color": "0.7", "lw": 0.5})],
                          f"{day}: experimental against analytical coast-down, every checked run", path)


def coastdown_day(res, day: str, path: Path) -> Path:
    """Study Appendix 4: mechanical and aerodynamic drag against speed for each run of a day (standard
    conditions, still air), with the day's pooled fit."""
    import numpy as np

    from fmtvproc.coastdown.fit import reference_density_kg_m3

    v = np.linspace(15.0, 90.0, 76)
    q = 0.5 * reference_density_kg_m3(res.settings) * res.vehicle.frontal_area_m2 * (v / KPH_PER_MPS) ** 2
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4))
    for run in res.prepared:
        if run.source.day != day:
            continue
        f = res.run_fits.get(run.source.name)
        if f is None or f.refused or "C" not in f.params:
            continue
        p = f.params
        a1.plot(v, p["A"] + p["B"] * v / KPH_PER_MPS + p["C"] * (v / KPH_PER_MPS) ** 2, lw=0.8,
                label=f"run {run.source.run}")
        a2.plot(v, q * p["a0"], lw=0.8)
    for scope, style in ((day, "k-"), (res.selected, "k--")):
        f = res.scope_fits.get(scope)
        if f is None or f.refused:
            continue
        p = f.params
        label = "day pooled" if scope == day else f"{scope} (selected)"
        a1.plot(v, p["A"] + p["B"] * v / KPH_PER_MPS + p["C"] * (v / KPH_PER_MPS) ** 2, style, lw=1.6, label=label)
        a2.plot(v, q * p["a0"], style, lw=1.6, label=label)
    a1.set_title(f"{day}: mechanical drag (standard conditions)", fontsize=9)
    a2.set_title(f"{day}: aerodynamic drag, zero yaw, still air", fontsize=9)
    for ax in (a1, a2):
        ax.set_xlabel("vehicle speed [km/h]")
        ax.set_ylabel("drag [N]")
    a1.legend(fontsize=6, ncol=2)
    a2.legend(fontsize=7)
    fig.tight_layout()
    return _save(fig, path)


def optimizer_curves(points, curves, title: str, path: Path) -> Path:
    """Cycle fuel against each shift point's speed in the optimizer's last sweep, relative to the point's best,
    with the chosen speed and the flat band (study Figures 35-41)."""
    last = points.groupby("event", sort=False).tail(1)
    n = len(last)
    cols = min(5, max(1, n))
    rows = max(1, math.ceil(n / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(3.0 * cols, 2.4 * rows), squeeze=False)
    for ax in axes.flat[n:]:
        ax.axis("off")
    for ax, r in zip(axes.flat, last.itertuples(), strict=False):
        c = curves[(curves.event == r.event) & (curves.iteration == r.iteration)].sort_values("speed_kph")
        best = c["fuel_g"].min()
        ax.plot(c["speed_kph"], c["fuel_g"] - best, ".-", color="tab:blue" if r.direction == "up" else "tab:orange",
                ms=3, lw=1)
        ax.axvline(r.best_kph, color="k", lw=0.8)
        if r.flat_lo_kph == r.flat_lo_kph:  # not NaN
            ax.axvspan(r.flat_lo_kph, r.flat_hi_kph, color="0.85", zorder=0)
        ax.set_title(f"{r.event}: {r.best_kph:.2f} km/h{' (flat)' if r.flat else ''}", fontsize=8)
        ax.set_xlabel("shift speed [km/h]", fontsize=7)
        ax.set_ylabel("fuel - best [g]", fontsize=7)
        ax.tick_params(labelsize=7)
    fig.suptitle(title, fontsize=9)
    # fixed margins for the fixed panel size: tight_layout draws the whole grid once more to measure it, a third
    # of the figure's time with 22 panels (issue 24)
    fig.subplots_adjust(left=0.25 / cols, right=1.0 - 0.01 / cols, bottom=0.25 / rows, top=1.0 - 0.32 / rows,
                        wspace=0.38, hspace=0.75)
    return _save(fig, path)


def cumulative_fuel(traces: dict, title: str, path: Path) -> Path:
    """Cumulative fuel [g] against time for several simulated traces (study Figures 42, 43, 51)."""
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for label, t in traces.items():
        ax.plot(t["time_s"], t["fuel_cum_g"], lw=1, label=f"{label}: {t['fuel_cum_g'].iloc[-1]:.0f} g")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("cumulative fuel [g]")
    return _finish(fig, ax, title, path)


def road_load_power(table, title: str, path: Path) -> Path:
    """Road-load power and the wheel power available in top gear [kW] against speed (study Figures 45/46)."""
    fig, ax = plt.subplots(figsize=(7, 4.5))
    v = table["vehicle_speed_kph"]
    ax.plot(v, table["road_load_power_kw"], "k", lw=1.5, label="road load")
    for col in table.columns:
        if col.startswith("wheel_power_"):
            ax.plot(v, table[col], lw=1, label=col.removeprefix("wheel_power_").removesuffix("_kw") + ", top gear WOT")
    ax.set_xlabel("vehicle speed [km/h]")
    ax.set_ylabel("power at the wheels [kW]")
    return _finish(fig, ax, title, path)


def gap_cumulative_fuel(tests, traces_before, traces_after, windows, title: str, path: Path) -> Path:
    """Cumulative fuel [g], the tests' mean meter reading against the model before and after the accepted
    effects, the difference, and the torque variation of the first test, measured against the model after
    (study Figure 34); the significant windows of the fuel-rate residual shaded."""
    import numpy as np

    fig, (ax, ax2, ax3) = plt.subplots(3, 1, figsize=(11, 7.5), sharex=True,
                                       gridspec_kw={"height_ratios": [3, 1.3, 1.6]})
    n = min(len(m.table) for m in tests)
    t = tests[0].table["time_s"].to_numpy()[:n]
    meas = np.mean([np.nancumsum(np.nan_to_num(m.table["fuel_flow_kgph"].to_numpy(float)[:n])) * 0.1 / KPH_PER_MPS
                    for m in tests], axis=0)
    before = np.mean([np.asarray(traces_before[m.test]["fuel_cum_g"])[:n] for m in tests], axis=0)
    after = np.mean([np.asarray(traces_after[m.test]["fuel_cum_g"])[:n] for m in tests], axis=0)
    dyn = np.mean([np.asarray(traces_before[(m.test, "dynamic")]["fuel_cum_g"])[:n] for m in tests], axis=0)
    ax.plot(t, meas, "k", lw=1.5, label=f"measured (mean of {len(tests)}): {meas[-1]:.0f} g")
    ax.plot(t, dyn, "tab:orange", lw=1, ls=":", label=f"model driven over the cycle (study Figure 34): {dyn[-1]:.0f} g")
    ax.plot(t, before, "tab:red", lw=1, label=f"model on the measured speed: {before[-1]:.0f} g")
    ax.plot(t, after, "tab:blue", lw=1, ls="--", label=f"model + accepted effects: {after[-1]:.0f} g")
    ax2.plot(t, before - meas, "tab:red", lw=1)
    ax2.plot(t, after - meas, "tab:blue", lw=1, ls="--")
    ax2.axhline(0, color="k", lw=0.5)
    first = tests[0]
    ax3.plot(t, first.table["engine_torque_nm"].to_numpy(float)[:n], "k", lw=0.6, label=f"{first.test} measured")
    ax3.plot(t, np.asarray(traces_after[first.test]["engine_torque_nm"], float)[:n], "tab:blue", lw=0.6,
             alpha=0.8, label="model + accepted effects")
    shaded = False
    for w in windows.itertuples():
        if w.significant:
            for a in (ax, ax2, ax3):
                a.axvspan(w.start_s, w.end_s, color="0.9", zorder=0)
            shaded = True
    ax.set_ylabel("cumulative fuel [g]")
    ax2.set_ylabel("model − measured [g]")
    ax3.set_ylabel("engine torque [N·m]")
    ax3.set_xlabel("time [s]")
    ax.set_title(title + (" — shaded: windows where the fuel-rate residual's mean changes significantly"
                          if shaded else ""), fontsize=9)
    ax.legend(fontsize=8)
    ax3.legend(fontsize=7, ncol=2, loc="upper right")
    fig.tight_layout()
    return _save(fig, path)


def gap_regions(regions, cycle: str, fuel_measured_g: float, title: str, path: Path) -> Path:
    """Where the fuel gap lies: model − measured fuel of the cycle's tests by speed band, gear and phase, before
    and after the accepted effects, as a share of the measured fuel (the ``regions`` table of the gap)."""
    import numpy as np

    kinds = [k for k in ("speed_band", "gear", "phase") if (regions["kind"] == k).any()]
    fig, axes = plt.subplots(1, max(len(kinds), 1), figsize=(4.2 * max(len(kinds), 1) + 0.8, 3.8), sharey=True,
                             squeeze=False)
    r = regions[(regions["cycle"] == cycle) & (regions["samples"] > 0)]
    for ax, kind in zip(axes[0], kinds, strict=False):
        part = r[r["kind"] == kind]
        names = list(dict.fromkeys(part["region"]))
        x = np.arange(len(names))
        for dx, model, colour in ((-0.2, "before", "tab:red"), (0.2, "after", "tab:blue")):
            g = part[part["model"] == model].set_index("region").reindex(names)["fuel_gap_g"].to_numpy(float)
            ax.bar(x + dx, 100.0 * g / fuel_measured_g, width=0.4, color=colour, label=f"{model} the effects")
        ax.set_xticks(x, names, rotation=30, ha="right", fontsize=7)
        ax.axhline(0, color="k", lw=0.6)
        ax.set_title(kind.replace("_", " "), fontsize=9)
        ax.grid(alpha=0.3, axis="y")
    axes[0, 0].set_ylabel("model − measured fuel [% of the measured]")
    axes[0, 0].legend(fontsize=7)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    return _save(fig, path)


def gap_engine_traces(test, trace_after, trace_dynamic, title: str, path: Path) -> Path:
    """Engine speed and torque against time, the truck against the model (study Figures 30–33): the model on
    the measured speed with the accepted effects, and the model driven over the cycle (the study's analytical
    run), over the whole test."""
    import numpy as np

    t = test.table["time_s"].to_numpy(float)
    n = t.size
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(13, 6), sharex=True)
    for ax, col, unit in ((a1, "engine_speed_rpm", "engine speed [rpm]"), (a2, "engine_torque_nm",
                                                                          "engine torque [N·m]")):
        ax.plot(t, test.table[col].to_numpy(float), "k", lw=0.7, label="measured")
        for trace, colour, label in ((trace_dynamic, "tab:orange", "model driven over the cycle"),
                                     (trace_after, "tab:blue", "model on the measured speed + accepted effects")):
            if trace is None:
                continue
            v = np.full(n, np.nan)
            got = np.asarray(trace[col], float)[:n]
            v[:got.size] = got
            ax.plot(t, v, color=colour, lw=0.6, alpha=0.85, label=label)
        ax.set_ylabel(unit)
        ax.grid(alpha=0.3)
    a1.legend(fontsize=7, ncol=3, loc="upper right")
    a2.set_xlabel("time [s]")
    a1.set_title(title, fontsize=9)
    fig.tight_layout()
    return _save(fig, path)


def cycle_alignment(tests, title: str, path: Path) -> Path:
    """The drive cycle's speed trace (study Figure 8) and each test's measured speed moved onto the cycle's time
    by the start found in its data, with the offset and how well it follows."""
    import numpy as np

    fig, ax = plt.subplots(figsize=(13, 4.2))
    cyc = tests[0].cycle
    ax.plot(cyc.time_s, cyc.speed_kph, color="0.6", lw=2.6, label=f"{cyc.name} (the cycle)", zorder=1)
    for m in tests:
        a = m.alignment
        t = m.table["time_s"].to_numpy(float) - (a.offset_s if a is not None else 0.0)
        label = m.test if a is None else (f"{m.test}: start {a.offset_s:.1f} s, RMSE {a.speed_rmse_kph:.2f} km/h"
                                          + ("" if a.follows else ", does not follow"))
        k = (t >= -5.0) & (t <= float(np.max(cyc.time_s)) + 5.0)
        ax.plot(t[k], m.table["vehicle_speed_kph"].to_numpy(float)[k], lw=0.6, alpha=0.8, label=label)
    ax.set_xlabel("time from the cycle's start [s]")
    ax.set_ylabel("vehicle speed [km/h]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=6.5, ncol=2, loc="upper right")
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    return _save(fig, path)


def fuel_economy_tests(table, summary, path: Path) -> Path:
    """Fuel economy per test with the campaign's mean ± SD, the test Grubbs' test marks and the mean without the
    most extreme test (study §4.4)."""
    import numpy as np

    fig, ax = plt.subplots(figsize=(9, 4))
    mpg = table["fuel_economy_mpg"].to_numpy(float)
    x = np.arange(mpg.size)
    g = summary["grubbs"]
    extreme = g["index"]
    colours = ["tab:red" if (i == extreme and g["outlier"]) else "tab:blue" for i in x]
    ax.bar(x, mpg, color=colours, width=0.6)
    a = summary["all"]
    ax.axhline(a["mean_mpg"], color="k", lw=1, label=f"mean {a['mean_mpg']:.2f} mi/gal (n = {a['n']})")
    ax.axhspan(a["mean_mpg"] - a["std_mpg"], a["mean_mpg"] + a["std_mpg"], color="0.85", zorder=0,
               label=f"± SD {a['std_mpg']:.3f} (COV {a['cov_pct']:.2f} %)")
    w = summary.get("without_most_extreme")
    if extreme is not None and w:
        ax.axhline(w["mean_mpg"], color="tab:green", lw=1, ls="--",
                   label=f"without {g['test']}: {w['mean_mpg']:.2f} (COV {w['cov_pct']:.2f} %)")
    for i, v in zip(x, mpg, strict=True):
        ax.annotate(f"{v:.2f}", (i, v), xytext=(0, 3), textcoords="offset points", ha="center", fontsize=7)
    ax.set_xticks(x, table["test"], rotation=30, ha="right", fontsize=7)
    lo = float(np.nanmin(mpg))
    ax.set_ylim(lo - 0.15 * (float(np.nanmax(mpg)) - lo + 0.1) - 0.2, float(np.nanmax(mpg)) + 0.25)
    ax.set_ylabel("fuel economy [mi/gal]")
    verdict = "" if extreme is None else (f"; Grubbs G = {g['statistic']:.2f} (critical {g['critical']:.2f}): "
                                          f"{g['test']} {'is an outlier (red)' if g['outlier'] else 'not an outlier'}")
    ax.set_title(f"fuel economy per drive-cycle test{verdict}", fontsize=9)
    ax.legend(fontsize=7, loc="lower right")
    ax.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    return _save(fig, path)


def variants_fuel(table, cycle: str, baseline_label: str, title: str, path: Path) -> Path:
    """End-of-cycle fuel of every variant (study Figures 43/51) and its fuel-mass reduction against the baseline
    with the 95 % band (study Figures 44/52), the study's values beside them."""
    import numpy as np

    t = table[table["cycle"] == cycle]
    x = np.arange(len(t))
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(13, 4.6))
    a1.bar(x - 0.2, t["fuel_g"], width=0.4, color="tab:blue", label="this campaign's model")
    study = t["study_fuel_g"].to_numpy(float)
    if np.isfinite(study).any():
        a1.bar(x + 0.2, study, width=0.4, color="0.6", label="study")
    for i, v in zip(x, t["fuel_g"], strict=True):
        a1.annotate(f"{v:.0f}", (i - 0.2, v), xytext=(0, 2), textcoords="offset points", ha="center", fontsize=6.5)
    a1.set_ylabel(f"fuel over {cycle} [g]")
    a1.legend(fontsize=7, loc="upper right")
    red = t["reduction_pct"].to_numpy(float)
    lo, hi = t["reduction_lo_pct"].to_numpy(float), t["reduction_hi_pct"].to_numpy(float)
    err = np.vstack([red - lo, hi - red])
    a2.bar(x - 0.2, red, width=0.4, color="tab:blue", label="this campaign's model, 95 % band")
    if np.isfinite(err).all():
        a2.errorbar(x - 0.2, red, yerr=np.maximum(err, 0.0), fmt="none", ecolor="k", capsize=3, lw=0.8)
    sred = t["study_reduction_pct"].to_numpy(float)
    if np.isfinite(sred).any():
        a2.bar(x + 0.2, sred, width=0.4, color="0.6", label="study")
    a2.axhline(0, color="k", lw=0.6)
    a2.set_ylabel(f"fuel-mass reduction against {baseline_label} [%]")
    a2.legend(fontsize=7)
    for ax in (a1, a2):
        ax.set_xticks(x, t["variant"], rotation=20, ha="right", fontsize=7)
        ax.grid(alpha=0.3, axis="y")
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    return _save(fig, path)


def converter_curve(curve, samples, title: str, path: Path) -> Path:
    """The converter in the form of the study's Figure 20: torque ratio and capacity factor against speed ratio,
    the samples, the fit with its 95 % band where the data cover it, and the configs' assumed curve."""
    fig, (ax_tr, ax_k) = plt.subplots(1, 2, figsize=(11, 4.2))
    moving = samples[samples["moving"]]
    ax_tr.plot(moving["sr"], moving["tr"], ".", ms=2, alpha=0.3, color="0.6", label="samples")
    ax_k.plot(samples["sr"], samples["k"], ".", ms=2, alpha=0.3, color="0.6", label="samples")
    for ax, col, se, cov, cfg in ((ax_tr, "tr", "tr_se", "covered_tr", "config_tr"),
                                  (ax_k, "k_factor_rpm_per_sqrt_nm", "k_factor_se_rpm_per_sqrt_nm", "covered_k",
                                   "config_k_factor_rpm_per_sqrt_nm")):
        c = curve[curve[cov]]
        ax.plot(curve["sr"], curve[cfg], "--", color="k", lw=1, label="configs (assumed)")
        ax.plot(curve["sr"], curve[col], ":", color="C0", lw=1, label="used beyond the data (configs' shape)")
        ax.fill_between(c["sr"], c[col] - 1.96 * c[se], c[col] + 1.96 * c[se], color="C0", alpha=0.25,
                        label="fitted, 95 %")
        ax.plot(c["sr"], c[col], "o-", color="C0", ms=3)
        ax.set_xlabel("speed ratio N_turbine / N_engine")
        ax.grid(alpha=0.3)
        ax.set_xlim(0, 1)
    ax_tr.set_ylabel("torque ratio T_turbine / T_pump")
    ax_tr.set_ylim(0.8, 2.6)
    ax_k.set_ylabel("capacity factor K = N / √T_pump [rpm/√(N·m)]")
    ax_k.set_ylim(0, 2.5 * float(curve["k_factor_rpm_per_sqrt_nm"].iloc[0]))
    ax_tr.legend(fontsize=7)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    return _save(fig, path)


def tornado(sensitivity, labels: dict, study_pct: dict, band: dict, title: str, path: Path) -> Path:
    """Per variant (a panel each, in the order of ``labels``), every assumption's fuel-mass reduction at its 2.5
    and 97.5 % values as a bar about the nominal reduction, the widest on top, with the whole band (``band``:
    variant -> (2.5 %, 97.5 %) of the joint draws) and the study's figure (a tornado figure)."""
    variants = [v for v in labels if v in set(sensitivity["variant"])]
    cols = 2 if len(variants) > 1 else 1
    rows = math.ceil(len(variants) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(6.5 * cols, 0.5 + 2.3 * rows), squeeze=False)
    for ax, v in zip(axes.flat, variants, strict=False):
        t = sensitivity[sensitivity["variant"] == v].sort_values("swing_pct")
        nom = float(t["reduction_nominal_pct"].iloc[0])
        y = range(len(t))
        lo = t[["reduction_at_low_pct", "reduction_at_high_pct"]].min(axis=1)
        hi = t[["reduction_at_low_pct", "reduction_at_high_pct"]].max(axis=1)
        ax.barh(list(y), (hi - lo).to_numpy(), left=lo.to_numpy(), color="tab:blue", alpha=0.6)
        ax.set_yticks(list(y), t["label"].tolist(), fontsize=7)
        lo_b, hi_b = band.get(v, (math.nan, math.nan))
        if lo_b == lo_b and hi_b == hi_b:
            ax.axvspan(lo_b, hi_b, color="0.85", zorder=0, label=f"band {lo_b:.2f} … {hi_b:.2f} %")
        ax.axvline(nom, color="k", lw=1, label=f"nominal {nom:.2f} %")
        s = study_pct.get(v, math.nan)
        if s == s:
            ax.axvline(s, color="tab:red", lw=1, ls="--", label=f"study {s:.2f} %")
        ax.set_title(labels.get(v, v), fontsize=8)
        ax.set_xlabel("fuel-mass reduction against the baseline [%]", fontsize=7)
        ax.legend(fontsize=6, loc="lower right")
        ax.grid(alpha=0.3, axis="x")
    for ax in list(axes.flat)[len(variants):]:
        ax.set_visible(False)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    return _save(fig, path)
