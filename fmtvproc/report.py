"""The campaign report (docs/contract.md §1, docs/report.md): the study's published figures beside this campaign's
results, every figure of the build, and the provenance of all of it.

Pure: :func:`build_report` takes tables and metadata already read (:class:`ReportInputs`) and the study's figures
(:class:`fmtvproc.config.report.StudyTables`) and returns a :class:`Report` of sections and formatted tables;
:mod:`fmtvproc.report_render` turns it into HTML and Markdown. Nothing here reads a file, prints or plots;
``fmtvproc.stages.report`` does the reading and writing.

Determinism: rows and files are iterated in sorted or artifact order, numbers are formatted with fixed decimals,
and no timestamp or absolute path enters the output, so the same inputs give the same bytes.
"""

from __future__ import annotations

import math
import numbers
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace

import numpy as np
import pandas as pd

from fmtvproc.config.report import StudyTables, StudyValue
from fmtvproc.errors import InputDataError

#: artifacts the report reads in full: key -> (path in the build folder, schema name, the stage that writes it)
TABLES = {
    "roadload": ("params/roadload.parquet", "roadload", "coastdown"),
    "roadload_runs": ("params/roadload_runs.parquet", "roadload_runs", "coastdown"),
    "anemometer": ("params/anemometer.parquet", "anemometer", "coastdown"),
    "coastdown_check": ("params/coastdown_check.parquet", "coastdown_check", "coastdown"),
    "fuel_economy": ("params/fuel_economy.parquet", "fuel_economy", "economy"),
    "bsfc_fit": ("params/bsfc_fit.parquet", "bsfc_fit", "bsfc"),
    "bsfc_map": ("params/bsfc_map.parquet", "bsfc_map", "bsfc"),
    "shift_schedule": ("params/shift_schedule.parquet", "shift_schedule", "shifts"),
    "converter": ("params/converter.parquet", "converter", "converter"),
    "driveline": ("params/driveline.parquet", "driveline", "converter"),
    "gap_per_test": ("gap/gap_per_test.parquet", "gap_per_test", "gap"),
    "gap_accepted": ("gap/accepted.parquet", "gap_accepted", "gap"),
    "gap_windows": ("gap/windows.parquet", "gap_windows", "gap"),
    "variants": ("sim/variants.parquet", "variants", "variants"),
    "variant_schedules": ("sim/variants_schedules.parquet", "variant_schedules", "variants"),
    "variant_sensitivity": ("sim/variants_sensitivity.parquet", "variant_sensitivity", "variants"),
}

#: keys of an artifact's ``fmtvproc.config`` that name a config, and the config kind they name
CONFIG_KEYS = {"vehicle": "vehicles", "track": "tracks", "settings": "coastdown", "transmission": "transmissions",
               "fuel": "fuels", "model": "models", "study": "variants", "dbc": "dbc", "cycle": "cycles",
               "cycles": "cycles", "primary_cycle": "cycles"}

#: the packages whose versions the provenance lists
PACKAGES = ("numpy", "pandas", "scipy", "statsmodels", "pyarrow", "matplotlib")

PRESENT, PARTIAL, MISSING = "present", "partial", "not run"
DASH = "—"


# ---------------------------------------------------------------------------------------------------------------
# inputs and outputs
# ---------------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ArtifactInfo:
    """One artifact's metadata (any Parquet file of the build), read without its data."""

    path: str  # relative to the build folder, '/'-separated
    schema: str
    version: str
    rows: int
    sha256: str
    sources: tuple  # ({"file": name, "sha256": hex}, ...)
    config: Mapping
    meta: Mapping


@dataclass(frozen=True)
class Figure:
    path: str  # relative to the build folder, '/'-separated
    data: bytes  # the PNG file as it is


@dataclass(frozen=True)
class FileHash:
    """A file the report lists with its hash: a raw campaign file or a config."""

    path: str  # as displayed: relative (campaign folder name, or configs/<kind>/<file>)
    sha256: str | None  # None: the file is missing
    size_bytes: int | None = None
    kind: str = ""
    used_by: tuple[str, ...] = ()


@dataclass(frozen=True)
class ReportInputs:
    """Everything :func:`build_report` needs, read at the edge.

    ``tables`` maps keys of :data:`TABLES` to loaded :class:`fmtvproc.artifacts.Artifact` objects (absent key: the
    artifact does not exist); ``artifacts`` lists every Parquet artifact of the build, sorted by path."""

    campaign: str
    build_label: str  # how the build folder is named in the report, e.g. "build/fmtv_m1078_2009"
    tables: Mapping
    artifacts: tuple[ArtifactInfo, ...]
    figures: tuple[Figure, ...]
    manifest_tests: tuple[Mapping, ...] = ()
    raw_files: tuple[FileHash, ...] = ()
    raw_note: str | None = None
    configs: tuple[FileHash, ...] = ()
    software: tuple[tuple[str, str], ...] = ()
    study_label: str = "configs/report/study_tables.toml"  # the study figures' config, as displayed
    # from the Markdown summary's folder to the build folder; None: no links (the summary lies outside the build)
    figure_link_prefix: str | None = "../"


@dataclass(frozen=True)
class Row:
    """One line of a comparison table: a quantity of this campaign beside the study's figure."""

    quantity: str
    unit: str
    campaign: object
    study: StudyValue | object | None = None
    decimals: int = 2
    note: str = ""
    compare: bool = True  # False: the two are shown but not subtracted (different definitions)


@dataclass(frozen=True)
class Table:
    title: str
    columns: tuple[str, ...]
    rows: tuple[tuple[str, ...], ...]
    note: str = ""
    collapsed: bool = False


@dataclass(frozen=True)
class Section:
    key: str
    title: str
    status: str  # PRESENT, PARTIAL or MISSING
    missing: tuple[str, ...] = ()
    paragraphs: tuple[str, ...] = ()
    tables: tuple[Table, ...] = ()
    figures: tuple[str, ...] = ()


@dataclass(frozen=True)
class Report:
    title: str
    campaign: str
    build_label: str
    version: str
    sections: tuple[Section, ...]
    figures: tuple[Figure, ...] = field(default=())
    figure_link_prefix: str | None = "../"

    def summary(self) -> dict:
        """Sections present / partial / not run, for ``--json``."""
        return {"sections": {s.key: s.status for s in self.sections},
                "missing": [m for s in self.sections for m in s.missing],
                "figures": len(self.figures)}


# ---------------------------------------------------------------------------------------------------------------
# formatting (fixed, locale-free)
# ---------------------------------------------------------------------------------------------------------------
def _is_number(v) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool | np.bool_)


def _missing(v) -> bool:
    return v is None or (_is_number(v) and not math.isfinite(float(v)))


def fmt(v, decimals: int = 2) -> str:
    """A value as text: fixed decimals for floats, thousands separators for integers, — for missing."""
    if isinstance(v, StudyValue):
        v = v.value
    if _missing(v):
        return DASH
    if isinstance(v, bool | np.bool_):
        return "yes" if v else "no"
    if isinstance(v, numbers.Integral):
        return f"{int(v):,}"
    if _is_number(v):
        text = f"{float(v):,.{decimals}f}"
        return text[1:] if re.fullmatch(r"-0[.,0]*", text) else text
    if isinstance(v, list | tuple):
        return ", ".join(fmt(x, decimals) for x in v)
    return str(v)


def printed_decimals(value) -> int:
    """Decimals of a number as entered (TOML floats keep their shortest repr: 819.135 -> 3, 6.1 -> 1)."""
    text = repr(float(value))
    return 0 if "e" in text or "." not in text else len(text.split(".")[1].rstrip("0"))


def fmt_study(sv, decimals: int = 2) -> str:
    """A study value as printed: the row's decimals, or more where the study printed more (819.135, 3921.26)."""
    if (isinstance(sv, StudyValue) and sv.printed and _is_number(sv.value)
            and not isinstance(sv.value, numbers.Integral)):
        decimals = max(decimals, min(printed_decimals(sv.value), 6))
    return fmt(sv, decimals)


def _difference(campaign, study, decimals: int, unit: str = "") -> str:
    if isinstance(study, StudyValue):
        study = study.value
    if _missing(campaign) or _missing(study):
        return DASH
    if _is_number(campaign) and _is_number(study):
        diff = float(campaign) - float(study)
        text = f"{diff:+,.{decimals}f}"
        if re.fullmatch(r"[+-]0[.,0]*", text):
            text = text[1:]
        if float(study) != 0.0 and unit != "%" and float(campaign) * float(study) > 0.0:
            rel = 100.0 * diff / abs(float(study))
            rel_text = f"{rel:+.1f}"
            rel_text = rel_text[1:] if rel_text in ("+0.0", "-0.0") else rel_text
            text += f" ({rel_text} %)"
        return text
    return "same" if fmt(campaign, decimals) == fmt(study, decimals) else "differs"


def comparison(title: str, rows: Sequence[Row], note: str = "", collapsed: bool = False) -> Table:
    """A side-by-side table: quantity, unit, this campaign, the study, the difference, the study's source."""
    has_note = any(r.note for r in rows)
    columns = ("quantity", "unit", "this campaign", "study", "difference (campaign − study)", "study source")
    columns += ("note",) if has_note else ()
    out, sources = [], {}
    for r in rows:
        source = r.study.source if isinstance(r.study, StudyValue) else ""
        mark = f"[{sources.setdefault(source, len(sources) + 1)}]" if source else DASH
        cells = (r.quantity, r.unit, fmt(r.campaign, r.decimals), fmt_study(r.study, r.decimals),
                 _difference(r.campaign, r.study, r.decimals, r.unit) if r.compare else DASH, mark)
        out.append(cells + ((r.note,) if has_note else ()))
    # each source once, under the table (a long study citation repeated in every row hid the numbers)
    listed = "Sources: " + "; ".join(f"[{k}] {src}" for src, k in sources.items()) + "." if sources else ""
    note = " ".join(x for x in (note, listed) if x)
    return Table(title=title, columns=columns, rows=tuple(out), note=note, collapsed=collapsed)


def data_table(title: str, columns: Sequence[str], rows: Sequence[Sequence], decimals: Sequence[int] | int = 2,
               note: str = "", collapsed: bool = False) -> Table:
    """A table of this campaign's values only; ``decimals`` per column (or one for all)."""
    decs = [decimals] * len(columns) if isinstance(decimals, int) else list(decimals)
    body = tuple(tuple(c if isinstance(c, str) else fmt(c, d) for c, d in zip(row, decs, strict=True))
                 for row in rows)
    return Table(title=title, columns=tuple(columns), rows=body, note=note, collapsed=collapsed)


def _pm(mean, spread, decimals: int) -> str:
    if _missing(mean):
        return DASH
    return f"{fmt(mean, decimals)} ± {fmt(spread, decimals)}" if not _missing(spread) else fmt(mean, decimals)


def _derived(value: float, text: str) -> StudyValue:
    return StudyValue(value, text, printed=False)


def _f(v) -> float:
    return float("nan") if v is None else float(v)


# ---------------------------------------------------------------------------------------------------------------
# sections
# ---------------------------------------------------------------------------------------------------------------
def _not_run(inp: ReportInputs, key: str) -> str:
    rel, _, stage = TABLES[key]
    return f"not run (no {inp.build_label}/{rel}; run `fmtvproc {stage}`)"


def _present(inp: ReportInputs, keys: tuple[str, ...]) -> tuple[dict, tuple[str, ...]]:
    """The section's tables that exist, and a "not run" line for each that does not."""
    got = {k: inp.tables[k] for k in keys if k in inp.tables}
    return got, tuple(_not_run(inp, k) for k in keys if k not in got)


def _status(present: int, needed: int) -> str:
    return MISSING if present == 0 else (PRESENT if present == needed else PARTIAL)


def _figures_under(inp: ReportInputs, *prefixes: str, exclude: tuple[str, ...] = ()) -> tuple[str, ...]:
    return tuple(f.path for f in inp.figures
                 if f.path.startswith(prefixes) and not any(x in f.path for x in exclude))


def _overview(inp: ReportInputs, study: StudyTables) -> Section:
    decoded = [a for a in inp.artifacts if a.schema.split("/")[0] == "decoded"]
    runs = [a for a in inp.artifacts if a.schema.split("/")[0] == "decoded_run"]
    by_test = {str(a.config.get("test", a.path.rsplit("/", 1)[-1].split(".")[0])): a for a in decoded}
    runs_per_test: dict[str, int] = {}
    for a in runs:
        t = str(a.config.get("test", ""))
        runs_per_test[t] = runs_per_test.get(t, 0) + 1
    manifest = {str(t.get("id")): t for t in inp.manifest_tests}
    rows = []
    for test in sorted(set(by_test) | set(manifest)):
        a, m = by_test.get(test), manifest.get(test, {})
        meta = a.meta if a else {}
        start = str(meta.get("start_utc") or "")[:19].replace("T", " ")
        weather = meta.get("weather_means") or {}
        period = _f(meta.get("period_s"))
        kind = str(m.get("kind") or (a.config.get("kind", "") if a else ""))
        rows.append((test, kind, str(m.get("cycle") or DASH), str(m.get("date") or DASH), start or DASH,
                     a.rows if a else "not decoded", a.rows * period if a else None,
                     _f(meta.get("clock_offset_s")), _f(weather.get("ambient_temp_c")), _f(weather.get("baro_kpa")),
                     runs_per_test.get(test, 0) if kind == "coastdown" else DASH))
    tables = []
    missing = []
    if rows:
        tables.append(data_table("Tests of the campaign", ("test", "kind", "cycle", "date", "start (UTC)",
                                                           "decoded samples", "duration [s]", "clock offset [s]",
                                                           "ambient [degC]", "pressure [kPa]", "coast-down runs"),
                                 rows, (0, 0, 0, 0, 0, 0, 1, 3, 1, 2, 0),
                                 note="Start, clock offset (CAN against LapDAQ) and the weather station's means as "
                                      "decode recorded them."))
    if not decoded:
        missing.append(f"not run (no {inp.build_label}/decoded/*.parquet; run `fmtvproc decode`)")
    paragraphs = (f"Campaign {inp.campaign}, build folder {inp.build_label}. Each section sets this campaign's "
                  f"results beside the reference study's published figures ({inp.study_label} and "
                  "the configs it reuses: every study value with the section, table or figure it comes from).",)
    return Section("overview", "Overview", PRESENT if decoded else MISSING, tuple(missing), paragraphs,
                   tuple(tables))


def _road_load(inp: ReportInputs, study: StudyTables) -> Section:
    keys = ("roadload", "roadload_runs", "anemometer")
    got, missing = _present(inp, keys)
    sv = study.values
    a_s, b_s, c_s = sv["road_load.f0_n"], sv["road_load.f1_n_per_kph"], sv["road_load.f2_n_per_kph2"]
    tables = []
    if "roadload" in got:
        t = got["roadload"].table
        sel = t[t["selected"].astype(bool)] if "selected" in t.columns else t.iloc[0:0]
        selected = sel.iloc[0] if len(sel) else t.iloc[-1]
        rows = []
        for r in t.itertuples(index=False):
            label = f"{r.scope}{' (selected)' if getattr(r, 'selected', False) else ''}"
            status = str(getattr(r, "status", ""))
            extra = "" if status in ("", "fitted") else f"; {status}: {getattr(r, 'reason', '')}"
            rows += [Row(f"f0 still air, standard conditions, {label}", "N", _f(r.f0_n), a_s, 1,
                         f"SE {fmt(_f(getattr(r, 'f0_se_n', None)), 2)}{extra}"),
                     Row(f"f1, {label}", "N/(km/h)", _f(r.f1_n_per_kph), b_s, 3,
                         f"SE {fmt(_f(getattr(r, 'f1_se_n_per_kph', None)), 4)}"),
                     Row(f"f2, {label}", "N/(km/h)²", _f(r.f2_n_per_kph2), c_s, 4,
                         f"SE {fmt(_f(getattr(r, 'f2_se_n_per_kph2', None)), 5)}")]
        for v_kph in (20.0, 50.0, 90.0):
            camp_n = _f(selected.f0_n) + _f(selected.f1_n_per_kph) * v_kph + _f(selected.f2_n_per_kph2) * v_kph ** 2
            study_n = a_s.value + b_s.value * v_kph + c_s.value * v_kph ** 2
            rows.append(Row(f"still-air road load at {v_kph:.0f} km/h, {selected.scope}", "N", camp_n,
                            _derived(study_n, "computed from study §6.1 A, B, C: A + B V + C V²"), 1))
        rows.append(Row("effective mass M_e used", "kg", _f(selected.get("effective_mass_kg")),
                        sv["road_load.effective_mass_kg"], 1))
        for r in t.itertuples(index=False):
            if str(r.scope) == "campaign":
                continue
            rows.append(Row(f"runs accepted, {r.scope}", "", int(getattr(r, "runs_accepted", 0)),
                            sv["road_load.min_runs_per_day"], 0,
                            f"{int(getattr(r, 'runs_rejected', 0))} rejected; the study's figure is a minimum"))
        tables.append(comparison("Road load (SAE J2263) against study §6.1", rows,
                                 note="f0, f1, f2 are the still-air road load at standard conditions "
                                      "(F = f0 + f1 V + f2 V², V in km/h); the study's A, B, C are the average of "
                                      "its 02-17-09 runs, corrected the same way (§4.5, §6.1)."))
        body = []
        for r in t.itertuples(index=False):
            body.append((str(r.scope), str(getattr(r, "status", "")),
                         _pm(_f(r.f0_n), _f(getattr(r, "f0_se_n", None)), 1),
                         _pm(_f(r.f1_n_per_kph), _f(getattr(r, "f1_se_n_per_kph", None)), 3),
                         _pm(_f(r.f2_n_per_kph2), _f(getattr(r, "f2_se_n_per_kph2", None)), 4),
                         _f(getattr(r, "mech_a_n", None)), _f(getattr(r, "mech_b_n_per_kph", None)),
                         _f(getattr(r, "mech_c_n_per_kph2", None)), _f(getattr(r, "a0", None)),
                         _f(getattr(r, "residual_sd_n", None)), _f(getattr(r, "precision_pct", None)),
                         _f(getattr(r, "ambient_temp_c", None)), _f(getattr(r, "baro_kpa", None)),
                         _f(getattr(r, "k_m", None)), _f(getattr(r, "k_a", None))))
        tables.append(data_table("Fits per day and pooled (this campaign)",
                                 ("scope", "status", "f0 [N]", "f1 [N/(km/h)]", "f2 [N/(km/h)²]", "A_m [N]",
                                  "B_m [N/(km/h)]", "C_m [N/(km/h)²]", "a0", "residual SD [N]", "precision [%]",
                                  "T [degC]", "p [kPa]", "K_m", "K_a"), body,
                                 (0, 0, 0, 0, 0, 1, 3, 4, 4, 2, 2, 1, 2, 4, 4)))
    if "roadload_runs" in got:
        r = got["roadload_runs"].table
        body = []
        for day, d in sorted(r.groupby("day", sort=True), key=lambda kv: str(kv[0])):
            statuses = ", ".join(f"{k} {v}" for k, v in sorted(d["status"].astype(str).value_counts().items()))

            def ms(col, dec, d=d):
                x = pd.to_numeric(d[col], errors="coerce") if col in d.columns else pd.Series(dtype=float)
                return _pm(float(x.mean()) if x.notna().any() else None,
                           float(x.std(ddof=1)) if x.notna().sum() > 1 else None, dec)

            body.append((str(day), len(d), statuses, float(d["duration_s"].mean()), int(d["points_analysed"].sum()),
                         ms("mech_a_n", 1), ms("mech_b_n_per_kph", 3), ms("mech_c_n_per_kph2", 4), ms("a0", 3),
                         ms("a2", 6), ms("a4", 9),
                         float(d["yaw_abs_max_deg"].max()) if "yaw_abs_max_deg" in d.columns else None))
        tables.append(data_table("Per-run J2263 coefficients, mean ± SD per day (this campaign)",
                                 ("day", "runs", "status", "duration [s] (mean)", "points analysed", "A_m [N]",
                                  "B_m [N/(km/h)]", "C_m [N/(km/h)²]", "a0", "a2", "a4", "max |yaw| [deg]"), body,
                                 (0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0, 1),
                                 note="The study prints no per-run coefficients, only the layout of its 11-column "
                                      "table (§4.5); its A, B, C above are the mean of its 02-17-09 runs."))
        cols = ("file", "duration_s", "points_analysed", "mech_a_n", "mech_b_n_per_kph", "mech_c_n_per_kph2",
                "a0", "a1", "a2", "a3", "a4", "status")
        body = [tuple(row.get(c) if c in r.columns else None for c in cols) for row in r.to_dict(orient="records")]
        body = [tuple(str(c) if i in (0, 11) else c for i, c in enumerate(row)) for row in body]
        tables.append(data_table("Per-run table in the study's 11-column layout (§4.5) (this campaign)",
                                 ("file", "duration [s]", "points analysed", "A_m [N]", "B_m [N/(km/h)]",
                                  "C_m [N/(km/h)²]", "a0", "a1", "a2", "a3", "a4", "status"), body,
                                 (0, 1, 0, 2, 4, 5, 4, 6, 6, 8, 10, 0), collapsed=True))
    if "anemometer" in got:
        an = got["anemometer"].table
        body = [(str(x["day"]), _pm(_f(x.get("rel_wind_factor")), _f(x.get("rel_wind_factor_se")), 4),
                 _pm(_f(x.get("angle_factor")), _f(x.get("angle_factor_se")), 3),
                 _pm(_f(x.get("angle_offset_deg")), _f(x.get("angle_offset_se_deg")), 2),
                 _f(x.get("wind_speed_mps")), _f(x.get("wind_from_deg")), _f(x.get("station_wind_speed_mps")),
                 _f(x.get("station_wind_from_deg")), int(x.get("points", 0)))
                for x in an.to_dict(orient="records")]
        tables.append(data_table("Anemometer calibration and wind per day (this campaign)",
                                 ("day", "speed factor", "angle factor", "angle offset [deg]", "wind [m/s]",
                                  "wind from [deg]", "station wind [m/s]", "station wind from [deg]", "points"),
                                 body, (0, 0, 0, 0, 2, 0, 2, 0, 0),
                                 note="The study applied no anemometer calibration it reports (§4.3, §4.5)."))
    present = len(got)
    return Section("road_load", "Road load (coast-down, SAE J2263)", _status(present, len(keys)), missing, (),
                   tuple(tables), _figures_under(inp, "params/coastdown/drag_", "params/coastdown/runs_"))


def _coastdown_times(inp: ReportInputs, study: StudyTables) -> Section:
    if "coastdown_check" not in inp.tables:
        return Section("coastdown_times", "Coast-down times (study §6.1, Figures 24/25)", MISSING,
                       (_not_run(inp, "coastdown_check"),))
    t = inp.tables["coastdown_check"].table
    sv = study.values
    days = {d.date: d for d in study.coastdown_days}
    rows = []
    if len(t):
        rows += [Row("timed window, from", "km/h", _f(t["window_hi_kph"].iloc[0]), sv["coastdown.window_hi_kph"], 0),
                 Row("timed window, to", "km/h", _f(t["window_lo_kph"].iloc[0]), sv["coastdown.window_lo_kph"], 0)]
    for day in sorted(set(t["day"].astype(str)) | set(days)):
        c = t[t["day"].astype(str) == day]
        s = days.get(day)
        have = len(c) > 0
        exp_s = np.array(s.experimental_s) if s else None
        anl_s = np.array(s.analytical_s) if s else None
        d_pct = 100.0 * (anl_s - exp_s) / anl_s if s else None
        src = s.source if s else ""  # the experimental column's source; Δ needs both columns

        def stud(value, what, s=s, src=src):
            return _derived(float(value), f"{src} ({what})") if s else None

        rows += [
            Row(f"{day}: runs compared", "", len(c) if have else None,
                StudyValue(len(s.runs), s.runs_source) if s else None, 0),
            Row(f"{day}: experimental time, mean", "s", float(c["experimental_s"].mean()) if have else None,
                stud(exp_s.mean(), "mean of the column") if s else None, 2),
            Row(f"{day}: analytical time in still air, mean", "s",
                float(c["analytical_std_s"].mean()) if have else None,
                _derived(float(anl_s.mean()), f"{s.analytical_source} (mean of the column)") if s else None, 2,
                f"printed average {fmt(s.analytical_average_s, 3)} s ({s.average_source})" if s else ""),
            Row(f"{day}: Δ time / analytical, mean", "%", float(c["delta_std_pct"].mean()) if have else None,
                stud(d_pct.mean(), "and the analytical column: mean of (analytical − experimental) / analytical")
                if s else None, 2),
            Row(f"{day}: |Δ time / analytical|, max", "%", float(c["delta_std_pct"].abs().max()) if have else None,
                stud(np.abs(d_pct).max(), "and the analytical column: largest |Δ| / analytical") if s else None, 2),
            Row(f"{day}: |Δ time / analytical| at the run's own wind, mean", "%",
                float(c["delta_pct"].abs().mean()) if have else None, None, 2,
                "the study simulated still air only"),
        ]
    tables = [comparison("Coast-down time from 90 to 20 km/h, experimental against analytical", rows,
                         note="Analytical: the fitted still-air road load at standard conditions, the study's "
                              "'ideal environmental conditions'; Δ = (analytical − experimental) / analytical, as "
                              "in Figures 24/25. The run's-own-wind line replays the wind each run met.")]
    body = [(str(x["test"]), int(x["run"]), str(x["day"]), _f(x["experimental_s"]), _f(x["analytical_std_s"]),
             _f(x["delta_std_s"]), _f(x["delta_std_pct"]), _f(x["analytical_s"]), _f(x["delta_pct"]))
            for x in t.to_dict(orient="records")]
    tables.append(data_table("Per run (this campaign)", ("test", "run", "day", "experimental [s]",
                                                         "analytical, still air [s]", "Δ [s]", "Δ [%]",
                                                         "analytical, own wind [s]", "Δ own wind [%]"),
                             body, (0, 0, 0, 2, 2, 2, 2, 2, 2), collapsed=True))
    body = []
    for s in study.coastdown_days:
        for run, e_s, a_s in zip(s.runs, s.experimental_s, s.analytical_s, strict=True):
            body.append((s.date, run, e_s, a_s, a_s - e_s, 100.0 * (a_s - e_s) / a_s))
    tables.append(data_table("Per run (study Figures 24/25, from the report config)",
                             ("day", "run", "experimental [s]", "analytical [s]", "Δ [s]", "Δ [%]"), body,
                             (0, 0, 1, 3, 3, 1), collapsed=True))
    return Section("coastdown_times", "Coast-down times (study §6.1, Figures 24/25)", PRESENT, (), (),
                   tuple(tables), _figures_under(inp, "params/coastdown/", exclude=("/drag_", "/runs_")))


def _fuel_economy(inp: ReportInputs, study: StudyTables) -> Section:
    title = "Fuel economy (study §4.4)"
    if "fuel_economy" not in inp.tables:
        return Section("fuel_economy", title, MISSING, (_not_run(inp, "fuel_economy"),))
    art = inp.tables["fuel_economy"]
    t, meta = art.table, art.meta
    sv = study.values
    grubbs = meta.get("grubbs") or {}
    outlier = grubbs.get("test") if grubbs.get("outlier") else None
    body = [(str(x["test"]), _f(x.get("duration_s")), _f(x.get("distance_km")), _f(x.get("fuel_meter_g")),
             _f(x.get("fuel_ecu_g")), _f(x.get("fuel_g")), str(x.get("source", "")), _f(x["fuel_economy_mpg"]),
             "Grubbs outlier" if x["test"] == outlier else "")
            for x in t.to_dict(orient="records")]
    tables = [data_table("Per test (this campaign)", ("test", "duration [s]", "distance [km]", "fuel, meter [g]",
                                                      "fuel, ECU [g]", "fuel used [g]", "from", "fuel economy [mi/gal]",
                                                      "note"), body, (0, 1, 3, 1, 1, 1, 0, 3, 0),
                         note="The study prints no per-test figures, only the statistics below.")]
    a = meta.get("all") or {}
    w = meta.get("without_most_extreme") or {}
    rows = [Row("drive-cycle tests", "", int(a.get("n", len(t))), sv["fuel_economy.tests"], 0),
            Row("fuel economy, mean", "mi/gal", _f(a.get("mean_mpg")), sv["fuel_economy.mean_mpg"], 2),
            Row("fuel economy, standard deviation (n − 1)", "mi/gal", _f(a.get("std_mpg")),
                sv["fuel_economy.std_mpg"], 3),
            Row("coefficient of variation", "%", _f(a.get("cov_pct")), sv["fuel_economy.cov_pct"], 2),
            Row("fuel economy, minimum", "mi/gal", _f(a.get("min_mpg")), sv["fuel_economy.min_mpg"], 2),
            Row("fuel economy, maximum", "mi/gal", _f(a.get("max_mpg")), sv["fuel_economy.max_mpg"], 2),
            Row("fuel used per test, mean", "g", float(t["fuel_g"].mean()) if "fuel_g" in t.columns else None,
                sv["correlation.experimental_fuel_g"], 1),
            Row("outlier (Grubbs, two-sided)", "", outlier or "none", sv["fuel_economy.outlier_test"], 0,
                f"G = {fmt(_f(grubbs.get('statistic')), 2)}, critical {fmt(_f(grubbs.get('critical')), 2)} at "
                f"alpha {fmt(_f(grubbs.get('alpha')), 2)}; the study judged its outlier by eye"),
            Row("without the most extreme test: tests", "", int(w["n"]) if "n" in w else None,
                sv["fuel_economy.without_outlier_tests"], 0, f"left out: {w.get('test', DASH)}"),
            Row("without the most extreme test: mean", "mi/gal", _f(w.get("mean_mpg")),
                sv["fuel_economy.without_outlier_mean_mpg"], 2),
            Row("without the most extreme test: standard deviation", "mi/gal", _f(w.get("std_mpg")),
                sv["fuel_economy.without_outlier_std_mpg"], 3),
            Row("without the most extreme test: coefficient of variation", "%", _f(w.get("cov_pct")),
                sv["fuel_economy.without_outlier_cov_pct"], 2)]
    tables.insert(0, comparison("Campaign statistics against study §4.4", rows))
    return Section("fuel_economy", title, PRESENT, (), (), tuple(tables), _figures_under(inp, "params/fuel_economy"))


def _bsfc(inp: ReportInputs, study: StudyTables) -> Section:
    title = "Fuel map (BSFC regression, study §4.4 and Appendix 1)"
    keys = ("bsfc_fit", "bsfc_map")
    got, missing = _present(inp, keys)
    sv = study.values
    tables, paragraphs = [], []
    if "bsfc_fit" in got:
        fit = got["bsfc_fit"]
        meta, cfg = fit.meta, fit.config
        steps = list(meta.get("steps") or [])
        study_steps = [("rows_combined", "all tests combined"), ("rows_after_torque_rate", "|d(%TQ)/dt| cut-off"),
                       ("rows_after_min_torque", "% torque ≥ 10"), ("rows_after_max_speed", "speed < 90 km/h")]
        rows = []
        for i in range(max(len(steps), len(study_steps))):
            step = steps[i] if i < len(steps) else {}
            key, what = study_steps[i] if i < len(study_steps) else (None, "")
            label = str(step.get("step") or what)
            rows.append(Row(f"rows after step {i + 1}: {label}", "", int(step["rows"]) if "rows" in step else None,
                            sv[f"bsfc.{key}"] if key else None, 0,
                            f"kept {fmt(_f(step.get('kept_pct')), 1)} %" if step else ""))
        if steps:
            rows.append(Row("rows kept in the end", "%", _f(steps[-1].get("kept_pct")), sv["bsfc.kept_pct"], 1))
        rows += [
            Row("torque-rate cut-off", "%/s", _f(cfg.get("torque_rate_max_pct_per_s")),
                sv["bsfc.torque_rate_cutoff_as_printed"], 2,
                "the study's unit is not stated: not comparable", compare=False),
            Row("derivative rounding", "decimals", cfg.get("derivative_decimals"), sv["bsfc.derivative_decimals"], 0),
            Row("minimum torque", "%", _f(cfg.get("min_torque_pct")), sv["bsfc.min_torque_pct"], 1),
            Row("speed limit of the steady-state points", "km/h", _f(cfg.get("max_speed_kph")),
                sv["bsfc.max_speed_kph"], 1),
            Row("regression terms", "", len(fit.table), sv["bsfc.terms"], 0),
            Row("observations in the regression", "", int(meta["n_obs"]) if "n_obs" in meta else None,
                sv["bsfc.rows_after_max_speed"], 0),
            Row("R²", "%", 100.0 * _f(meta.get("r_squared")), sv["bsfc.r_squared_pct"], 2),
            Row("R² adjusted", "%", 100.0 * _f(meta.get("r_squared_adj")), sv["bsfc.r_squared_adj_pct"], 2),
            Row("S, residual standard error of the fuel rate", "kg/h", _f(meta.get("s_kgph")), sv["bsfc.s_kgph"], 4),
        ]
        lag = meta.get("meter_lag") or {}
        if lag:
            rows.append(Row("fuel-meter lag, time constant", "s", _f(lag.get("time_constant_s")), None, 3,
                            "estimated and undone before the filter; the study observed the lag (§4.4)"))
        if "bsfc_map" in got:
            m = got["bsfc_map"].table
            fitted = m[(m["cell"].astype(str) == "fitted") & m["bsfc_gpkwh"].notna()] if "cell" in m.columns else m
            if len(fitted):
                best = fitted.loc[fitted["bsfc_gpkwh"].idxmin()]
                rows.append(Row("lowest BSFC of the fitted map cells", "g/kWh", _f(best["bsfc_gpkwh"]), None, 1,
                                f"at {fmt(_f(best['engine_speed_rpm']), 0)} rpm, "
                                f"{fmt(_f(best['engine_torque_nm']), 0)} N·m"))
        tables.append(comparison("Steady-state filter and regression against study §4.4 / Appendix 1", rows))
        c = fit.table
        body = [(str(x["term"]), f"{_f(x['coef']):.6e}", f"{_f(x['std_err']):.3e}", _f(x.get("t")),
                 f"{_f(x.get('p')):.3g}") for x in c.to_dict(orient="records")]
        tables.append(data_table("Regression coefficients, fuel rate [kg/h] over N [rpm] and T [N·m] (this campaign)",
                                 ("term", "coefficient", "standard error (HAC)", "t", "p"), body, (0, 0, 0, 2, 0)))
        paragraphs += [f"warning recorded by bsfc: {w}" for w in meta.get("warnings") or []]
    return Section("bsfc", title, _status(len(got), len(keys)), missing, tuple(paragraphs), tuple(tables),
                   _figures_under(inp, "params/bsfc_"))


def _pair_rows(label: str, campaign: Mapping, study_vals: Mapping, printed: Mapping, decimals: int,
               unit: str) -> list[Row]:
    rows = []
    for pair in sorted(set(campaign) | set(study_vals), key=lambda p: (min(p), max(p))):
        c = campaign.get(pair, {})
        s = study_vals.get(pair)
        note = c.get("note", "")
        if pair in printed:
            note = (note + "; " if note else "") + f"printed {fmt(printed[pair], 2)} (read as transposed)"
        rows.append(Row(f"{label} {pair[0]}-{pair[1]}", unit, c.get("value"), s, decimals, note))
    return rows


def _shifts(inp: ReportInputs, study: StudyTables) -> Section:
    title = "Shift schedule (study §4.4, Figure 28)"
    if "shift_schedule" not in inp.tables:
        return Section("shifts", title, MISSING, (_not_run(inp, "shift_schedule"),))
    art = inp.tables["shift_schedule"]
    t, meta, cfg = art.table, art.meta, art.config
    sched = study.measured_schedule
    up, down = {}, {}
    for x in t.to_dict(orient="records"):
        pair = (int(x["from_gear"]), int(x["to_gear"]))
        note = (f"median {fmt(_f(x.get('median_kph')), 2)}, SD {fmt(_f(x.get('std_kph')), 2)}, "
                f"n = {fmt(x.get('count'))}")
        (up if str(x["direction"]) == "up" else down)[pair] = {"value": _f(x["speed_kph"]), "note": note}
    rows = _pair_rows("up", up, sched.up_kph, sched.printed_up_kph, 2, "km/h")
    rows += _pair_rows("down", down, sched.down_kph, sched.printed_down_kph, 2, "km/h")
    skipped = sorted(str(s) for s in meta.get("skipped") or [])
    sv = study.values
    tests = [str(x) for x in cfg.get("tests") or []]
    rows += [Row("pairs skipped", "", ", ".join(skipped) or "none",
                 StudyValue(", ".join(sorted(sv["shifts.skipped"].value)), sv["shifts.skipped"].source), 0),
             Row("tests the schedule is mined from", "", ", ".join(tests) or DASH, sv["shifts.source_test"], 0,
                 compare=False),
             Row("request-to-shift latency", "s", _f(meta.get("latency_s")), None, 3,
                 "estimated from the data; the study used the request, not the shift (§4.4 step 2)"),
             Row("order problems", "", "; ".join(str(p) for p in meta.get("order_problems") or []) or "none", None)]
    note = (f"Study values from configs/shift_schedules/{sched.config}.toml; the speeds the campaign mines are the "
            "mean vehicle speed at the shift request.")
    return Section("shifts", title, PRESENT, (), (), (comparison("Shift speeds per gear pair", rows, note=note),),
                   _figures_under(inp, "params/figures/", exclude=("converter",)))


def _converter(inp: ReportInputs, study: StudyTables) -> Section:
    title = "Torque converter (study §5.2.2, Figure 20)"
    got, missing = _present(inp, ("converter", "driveline"))
    if "converter" not in got:
        return Section("converter", title, MISSING, missing)
    art = got["converter"]
    t, meta, sv = art.table, art.meta, study.values
    both = t[t["covered"].astype(bool)]
    lowest = both.iloc[0] if len(both) else None
    rows = [Row("speed ratios the launches cover (K and TR)", "",
                f"{fmt(_f(both['sr'].min()), 2)}–{fmt(_f(both['sr'].max()), 2)}" if len(both) else "none", None, 0,
                "beyond them the configs' assumed shape, scaled to the nearest covered node")]
    if bool(t["covered_k"].iloc[0]):
        rows.append(Row("capacity factor K at stall (SR 0)", "rpm/√(N·m)", _f(t["k_factor_rpm_per_sqrt_nm"].iloc[0]),
                        None, 1, f"± {fmt(_f(t['k_factor_se_rpm_per_sqrt_nm'].iloc[0]), 1)}; the configs assume "
                                 f"{fmt(_f(t['config_k_factor_rpm_per_sqrt_nm'].iloc[0]), 1)} (Figure 20 is not "
                                 "tabulated)"))
    if lowest is not None:
        rows.append(Row(f"torque ratio at SR {fmt(_f(lowest['sr']), 2)} (the lowest covered)", "", _f(lowest["tr"]),
                        None, 3, f"± {fmt(_f(lowest['tr_se']), 3)}; the configs assume "
                                 f"{fmt(_f(lowest['config_tr']), 3)}"))
    rows.append(Row("stall torque ratio (SR 0)", "", _f(t["tr"].iloc[0]), sv.get("converter.stall_torque_ratio"), 3,
                    "measured" if bool(t["covered_tr"].iloc[0]) else
                    "not measured (a stand's wheel force is the brakes'): the configs' shape, scaled", compare=False))
    if "driveline" in got:
        d = got["driveline"].table
        locked = d[d["n_lockups"] > 0]
        for r in locked.itertuples():
            rows.append(Row(f"lock-up speed, gear {r.gear}", "km/h", _f(r.lockup_kph),
                            sv.get("converter.lockup_speed_kph"), 2,
                            f"{r.n_lockups} lock-ups; the flag rises at {fmt(_f(r.lockup_flag_kph), 2)} km/h"))
    rows.append(Row("output mass from the locked accelerations", "kg", _f(meta.get("output_mass_kg")),
                    sv.get("road_load.effective_mass_kg"), 0, f"± {fmt(_f(meta.get('output_mass_se_kg')), 0)}; "
                                                             "used for the torque ratio only"))
    source = meta.get("parasitic_source")
    rows.append(Row("accessories' load taken off the pump", "kW", _f(meta.get("parasitic_w")) / 1000.0, None, 2,
                    "from the engine idling in neutral (the coast-downs)" if source == "neutral idle" else
                    "none known: no test idles in neutral; an accessory reads as converter load"))
    left = meta.get("left_out") or {}
    rows.append(Row("tests left out of the curve", "", "; ".join(f"{k}: {v}" for k, v in left.items()) or "none",
                    None, 0))
    curve_rows = tuple(
        (fmt(_f(r.sr), 2), fmt(_f(r.k_factor_rpm_per_sqrt_nm), 1), fmt(_f(r.k_factor_se_rpm_per_sqrt_nm), 1),
         fmt(_f(r.tr), 3), fmt(_f(r.tr_se), 3), fmt(_f(r.config_k_factor_rpm_per_sqrt_nm), 1), fmt(_f(r.config_tr), 3),
         f"{r.source_k} / {r.source_tr}") for r in t.itertuples())
    curve = Table("The curve the model uses", ("SR", "K", "K SE", "TR", "TR SE", "configs' K", "configs' TR",
                                               "source (K / TR)"), curve_rows,
                  note="K in rpm/√(N·m); SE the standard error (bootstrap over launches and stands, with the torque's "
                       "resolution, the efficiency and the climb); the simulator, gap and variants take this curve "
                       "on the gearbox it was measured on", collapsed=True)
    status = PRESENT if not missing else PARTIAL
    return Section("converter", title, status, missing, (), (comparison("Converter from the campaign", rows), curve),
                   _figures_under(inp, "params/figures/converter"))


def _simulations(inp: ReportInputs, study: StudyTables) -> Section:
    title = "Simulations (fmtvproc simulate, study §5-§7)"
    traces = [a for a in inp.artifacts if a.schema.split("/")[0] == "sim_trace"]
    if not traces:
        return Section("simulations", title, MISSING,
                       (f"not run (no {inp.build_label}/sim/<model>_<cycle>.parquet; run `fmtvproc simulate`)",))
    body, rows = [], []
    for a in traces:
        s = (a.meta.get("summary") or {})
        model, cycle, method = str(a.config.get("model", "")), str(a.config.get("cycle", "")), \
            str(a.config.get("method", ""))
        body.append((a.path, model, cycle, method, _f(s.get("fuel_g")), _f(s.get("distance_km")),
                     _f(s.get("fuel_economy_mpg")), _f(s.get("rms_error_kph")), _f(s.get("power_limited_s"))))
        variant = study.simulations.get((model, cycle))
        if variant is not None and method == "dynamic":
            rows.append(Row(f"{model} over {cycle}, fuel", "g", _f(s.get("fuel_g")),
                            study.values.get(f"variants.{variant}.fuel_g"), 1,
                            f"the study's {variant} ({study.variant_labels.get(variant, '')})"))
            if variant == study.correlation_variant:
                rows.append(Row(f"{model} over {cycle}, fuel economy", "mi/gal", _f(s.get("fuel_economy_mpg")),
                                study.values["correlation.model_mpg"], 2))
    tables = []
    if rows:
        calibrated = study.values[f"variants.{study.correlation_variant}.fuel_g"]
        tables.append(comparison("Models over the study's cycle against the study's GT-Drive results", rows,
                                 note="simulate runs the configs' parameters (not the campaign's fits) with the "
                                      "study's printed schedules. The configs' fuel map has its efficiency "
                                      "calibrated so that the baseline model gives the study's "
                                      f"{fmt_study(calibrated)} g over {study.correlation_cycle}: that "
                                      "row agrees by construction, and the others keep their ratios to it."))
    tables.append(data_table("Simulated traces (this campaign)", ("artifact", "model", "cycle", "method", "fuel [g]",
                                                                  "distance [km]", "fuel economy [mi/gal]",
                                                                  "speed RMS error [km/h]", "power-limited [s]"),
                             body, (0, 0, 0, 0, 1, 3, 2, 2, 1)))
    return Section("simulations", title, PRESENT, (), (), tuple(tables),
                   _figures_under(inp, "sim/", exclude=("sim/variants/",)))


def _models(inp: ReportInputs, study: StudyTables) -> Section:
    """Which model each section ran, with its fuel of the study's baseline over the study's cycle: the sections
    compare different models with the study's one GT-Drive figure (issue 23: three baselines, unnamed)."""
    title = "Which model is which"
    cycle, variant = study.correlation_cycle, study.correlation_variant
    study_g = study.values.get(f"variants.{variant}.fuel_g")
    rows = []
    for a in inp.artifacts:
        if a.schema.split("/")[0] != "sim_trace" or str(a.config.get("cycle", "")) != cycle or \
                str(a.config.get("method", "")) != "dynamic" or study.simulations.get(
                    (str(a.config.get("model", "")), cycle)) != variant:
            continue
        rows.append(Row(f"Simulations: {a.config.get('model')} (`{a.path}`)", "g",
                        _f((a.meta.get("summary") or {}).get("fuel_g")), study_g, 1,
                        "the model config as shipped (configs' road load, fuel map and schedule), the cycle driven "
                        "at standard conditions"))
    if "gap_per_test" in inp.tables:
        art = inp.tables["gap_per_test"]
        t = art.table
        fitted = art.config.get("fitted", True)
        params = "the campaign's fitted road load, fuel map and schedule" if fitted else "the configs' parameters"
        for model, words in (("before", f"{params}, each test's own conditions (weather, mass), averaged over the "
                                        "tests"),
                             ("after", "the same with the effects the gap accepted")):
            part = t[(t["cycle"].astype(str) == cycle) & (t["model"].astype(str) == model)]
            if len(part) and "fuel_model_dynamic_g" in part.columns:
                rows.append(Row(f"Correlation gap, {model} (`{TABLES['gap_per_test'][0]}`)", "g",
                                float(part["fuel_model_dynamic_g"].mean()), study_g, 1, words))
    if "variants" in inp.tables:
        art = inp.tables["variants"]
        t = art.table
        base = t[(t["cycle"].astype(str) == cycle) & (t["variant"].astype(str) == variant)]
        if len(base):
            rows.append(Row(f"AMT comparison: {variant} (`{TABLES['variants'][0]}`)", "g",
                            float(base["fuel_g"].iloc[0]), study_g, 1,
                            str(art.meta.get("model", "")) + ", the cycle driven at standard conditions"))
    if not rows:
        return Section("models", title, MISSING, ("no model run yet (run `fmtvproc simulate`, `fmtvproc gap` or "
                                                  "`fmtvproc variants`)",))
    return Section("models", title, PRESENT, (), (
        f"Each section runs its own model of the study's baseline ({variant}); all are set against the study's one "
        f"GT-Drive figure over {cycle}. Read a section's difference from the study with its model in mind.",),
        (comparison(f"The study's baseline over {cycle} in each section", rows),))


def _gap_cycle(cycle: str, c, got: dict, study: StudyTables) -> Table:
    """The gap section's comparison over one cycle: the tests' means before and after the accepted effects, beside
    the study's figures where the cycle is the study's."""
    sv = study.values
    b, a = c[c["model"].astype(str) == "before"], c[c["model"].astype(str) == "after"]
    is_study = cycle == study.correlation_cycle

    def mean(frame, col):
        return float(frame[col].mean()) if col in frame.columns and len(frame) else None

    def gap_pct(frame, col):
        m, x = mean(frame, col), mean(frame, "fuel_measured_g")
        return None if m is None or x is None else 100.0 * (m / x - 1.0)

    model_g = sv.get(f"variants.{study.correlation_variant}.fuel_g")
    exp_g = sv["correlation.experimental_fuel_g"]

    def st(value, is_study=is_study):
        return value if is_study else None

    rows = [Row("tests", "", int(len(b)), None, 0),
            Row("measured fuel, mean of the tests", "g", mean(b, "fuel_measured_g"), st(exp_g), 1),
            Row("model fuel over the cycle (dynamic), before", "g", mean(b, "fuel_model_dynamic_g"),
                st(model_g), 1, "the study's baseline model"),
            Row("model fuel over the cycle (dynamic), after", "g", mean(a, "fuel_model_dynamic_g"), None, 1,
                "with the accepted effects"),
            Row("end-of-cycle difference, model − measured, before", "g",
                None if mean(b, "fuel_model_dynamic_g") is None else
                mean(b, "fuel_model_dynamic_g") - mean(b, "fuel_measured_g"),
                st(sv["correlation.end_of_cycle_difference_g"]), 1),
            Row("end-of-cycle difference, model − measured, after", "g",
                None if mean(a, "fuel_model_dynamic_g") is None else
                mean(a, "fuel_model_dynamic_g") - mean(a, "fuel_measured_g"), None, 1),
            Row("fuel gap, model / mean measured − 1, before (dynamic)", "%",
                gap_pct(b, "fuel_model_dynamic_g"),
                st(_derived(100.0 * (model_g.value / exp_g.value - 1.0),
                            f"computed from study §6.4: {fmt(model_g.value)} g / {fmt(exp_g.value)} g − 1"))
                if model_g else None, 2),
            Row("fuel gap, after (dynamic)", "%", gap_pct(a, "fuel_model_dynamic_g"), None, 2),
            Row("fuel gap on the measured speed (kinematic), before", "%", gap_pct(b, "fuel_model_g"),
                None, 2),
            Row("fuel gap on the measured speed (kinematic), after", "%", gap_pct(a, "fuel_model_g"),
                None, 2)]
    for col, what, unit, dec in (("torque_rmse_nm", "torque RMSE", "N·m", 1),
                                 ("torque_rmse_holdout_nm", "torque RMSE, held-out blocks", "N·m", 1),
                                 ("fuel_rate_rmse_kgph", "fuel-rate RMSE", "kg/h", 3),
                                 ("engine_speed_rmse_rpm", "engine-speed RMSE", "rpm", 1),
                                 ("gear_agreement_pct", "gear agreement", "%", 2)):
        if col in c.columns:
            rows += [Row(f"{what}, before", unit, mean(b, col), None, dec),
                     Row(f"{what}, after", unit, mean(a, col), None, dec)]
    if "gap_accepted" in got:
        acc = got["gap_accepted"].table
        text = "; ".join(f"{x['effect']} ({x['params']})" for x in acc.to_dict(orient="records")) or "none"
        rows.append(Row("effects accepted", "", text, st(sv["correlation.accepted_effects"]), 0,
                        compare=False))
        level = got["gap_accepted"].meta.get("road_load_level") or {}
        if level:
            text = (f"{fmt(_f(level['level_pct']), 2)} % ± {fmt(1.96 * _f(level['se_pct']), 2)} "
                    f"(z {fmt(_f(level['z']), 1)}), "
                    + ("taken into 'after'" if level.get("applied") else
                       f"not taken in: {level.get('not_applied_why', '')}"))
            rows.append(Row("rolling resistance at the tests' conditions, after the effects", "", text, None, 0,
                            compare=False))
    if "gap_windows" in got:
        w = got["gap_windows"].table
        w = w[w["cycle"].astype(str) == cycle]
        sig = w[w["significant"].astype(bool)] if "significant" in w.columns else w.iloc[0:0]
        text = "; ".join(f"{fmt(_f(x['start_s']), 0)}-{fmt(_f(x['end_s']), 0)} s, "
                         f"{fmt(_f(x['fuel_gap_g']), 1)} g" for x in sig.to_dict(orient="records")) or "none"
        win = sv["correlation.unresolved_window_s"]
        rows.append(Row("significant disagreement windows", "s", text,
                        st(StudyValue(f"{fmt(win.value[0], 0)}-{fmt(win.value[1], 0)}", win.source)), 0,
                        compare=False))
    return comparison(f"Model against truck over {cycle}, before and after the accepted effects", rows,
                      note="Means over the tests; the study compared one model run with the mean of its seven "
                           "tests." if is_study else "The study ran one cycle only.")


def _gap_tests(t) -> Table:
    """The gap section's table of every test's fuel before and after."""
    body = []
    for test in sorted(t["test"].astype(str).unique()):
        for cycle in sorted(t[t["test"].astype(str) == test]["cycle"].astype(str).unique()):
            sel = t[(t["test"].astype(str) == test) & (t["cycle"].astype(str) == cycle)]
            b = sel[sel["model"].astype(str) == "before"]
            a = sel[sel["model"].astype(str) == "after"]

            def one(frame, col):
                return _f(frame[col].iloc[0]) if len(frame) and col in frame.columns else None

            body.append((test, cycle, one(b, "fuel_measured_g"), one(b, "fuel_model_g"),
                         one(b, "fuel_gap_pct"), one(a, "fuel_model_g"), one(a, "fuel_gap_pct"),
                         one(b, "fuel_gap_dynamic_pct"), one(a, "fuel_gap_dynamic_pct")))
    return data_table("Per test (this campaign)", ("test", "cycle", "measured [g]", "model before [g]",
                                                   "gap before [%]", "model after [g]", "gap after [%]",
                                                   "dynamic gap before [%]", "dynamic gap after [%]"),
                      body, (0, 0, 1, 1, 2, 1, 2, 2, 2), collapsed=True,
                      note="Gap = model / measured − 1; model on the measured speed (kinematic) unless 'dynamic'.")


def _gap_accepted(acc) -> Table:
    """The gap section's table of the accepted effects."""
    body = [(str(x["effect"]), str(x["measure"]), int(x["round"]), _f(x["win_rate"]), _f(x["shrink_pct"]),
             str(x["params"]), str(x["interval"])) for x in acc.to_dict(orient="records")]
    return data_table("Accepted effects (this campaign)", ("effect", "measure", "round", "win rate",
                                                           "measure shrinks [%]", "parameters", "95 % interval"),
                      body, (0, 0, 0, 3, 1, 0, 0))


def _gap(inp: ReportInputs, study: StudyTables) -> Section:
    title = "Correlation gap, model against truck (study §6.4)"
    keys = ("gap_per_test", "gap_accepted", "gap_windows")
    got, missing = _present(inp, keys)
    tables = []
    if "gap_per_test" in got:
        t = got["gap_per_test"].table
        for cycle in sorted(t["cycle"].astype(str).unique()):
            tables.append(_gap_cycle(cycle, t[t["cycle"].astype(str) == cycle], got, study))
        tables.append(_gap_tests(t))
    if "gap_accepted" in got:
        tables.append(_gap_accepted(got["gap_accepted"].table))
    paragraphs = []
    if "gap_per_test" in got:
        cfg = got["gap_per_test"].config
        params = ("the campaign's fitted road load, fuel map and measured schedule" if cfg.get("fitted", True)
                  else "the configs' parameters (--no-fitted)")
        paragraphs.append(f"Model: {cfg.get('model', 'the analysis model')} with {params}, at each test's own "
                          "conditions (weather, mass); 'after' adds the accepted effects, and the rolling "
                          "resistance's level at the tests' conditions where the data fix it (a condition of the "
                          "tests, like the grade: it is not in the model config the gap writes).")
    return Section("gap", title, _status(len(got), len(keys)), missing, tuple(paragraphs), tuple(tables),
                   _figures_under(inp, "gap/"))


def _amt_study_cycle(cycle: str, c, baseline: str, study: StudyTables) -> Table:
    """The AMT section's comparison over the study's cycle: each variant's fuel, reduction and mi/gal gain against
    the baseline beside Figures 44/52, and the AMTs' average reductions at each axle ratio."""
    sv = study.values
    base_study = sv.get(f"variants.{baseline}.fuel_g")
    base = c[c["variant"].astype(str) == baseline]
    base_mpg = _f(base["fuel_economy_mpg"].iloc[0]) if len(base) else None
    base_axle = _f(base["axle_ratio_overall"].iloc[0]) if len(base) and "axle_ratio_overall" in c.columns else None
    base_box = str(base["transmission"].iloc[0]) if len(base) and "transmission" in c.columns else ""
    rows, groups = [], {"base": ([], []), "revised": ([], [])}
    for x in c.to_dict(orient="records"):
        v = str(x["variant"])
        s_fuel = sv.get(f"variants.{v}.fuel_g")
        band = (f"95 % band {fmt(_f(x.get('reduction_lo_pct')), 2)} … "
                f"{fmt(_f(x.get('reduction_hi_pct')), 2)} %; distance "
                f"{fmt(_f(x.get('distance_vs_baseline_pct')), 1)} % against the baseline's")
        rows.append(Row(f"{v}: fuel", "g", _f(x["fuel_g"]), s_fuel, 1, str(x.get("label", ""))))
        if v == baseline:
            continue
        s_red = None
        if s_fuel is not None and base_study is not None:
            s_red = _derived(100.0 * (base_study.value - s_fuel.value) / base_study.value,
                             f"computed as (baseline − variant) / baseline from {s_fuel.source} and "
                             f"{base_study.source}")
        rows.append(Row(f"{v}: fuel-mass reduction against {baseline}", "%", _f(x["reduction_pct"]),
                        s_red, 2, band))
        gain_mpg = None if base_mpg is None else _f(x["fuel_economy_mpg"]) - base_mpg
        rows.append(Row(f"{v}: fuel-economy gain against {baseline}", "mi/gal", gain_mpg,
                        sv.get(f"amt.mpg_gain_mpg.{v}"), 2,
                        f"{fmt(_f(x.get('mpg_gain_pct')), 2)} % gain in mi/gal"))
        if str(x.get("transmission", "")) != base_box and v != baseline:
            same_axle = base_axle is not None and abs(_f(x.get("axle_ratio_overall")) - base_axle) < 1e-9
            groups["base" if same_axle else "revised"][0].append(_f(x["reduction_pct"]))
            if s_red is not None:
                groups["base" if same_axle else "revised"][1].append(s_red.value)
    for g, key, what in (("base", "amt.average_reduction_base_axle_pct", "the base axle ratio"),
                         ("revised", "amt.average_reduction_revised_fd_pct", "the revised final drive")):
        camp_pct, study_pct = groups[g]
        if camp_pct:
            own = (f"; the mean of the study's own reductions of these variants is "
                   f"{fmt(float(np.mean(study_pct)), 2)} %" if study_pct else "")
            rows.append(Row(f"AMT average fuel-mass reduction at {what}", "%", float(np.mean(camp_pct)),
                            sv[key], 2, f"mean of {len(camp_pct)} variants{own}"))
    return comparison(f"Variants over {cycle} against study Figures 44/52", rows,
                      note="Reduction = (baseline − variant) / baseline fuel mass, as in Figure 52; the band is the "
                           "campaign's 95 % paired band of the fitted parameters and of what the model assumes (the "
                           "converter, the AMTs' shift and launch, the gearbox efficiencies).")


def _amt_all_variants(cycle: str, c, study_cycle: str) -> Table:
    """The AMT section's table of every variant over one cycle."""
    body = [(str(x["variant"]), str(x.get("label", "")), _f(x["fuel_g"]), _f(x.get("delta_g")),
             _pm(_f(x["reduction_pct"]), None, 2),
             f"{fmt(_f(x.get('reduction_lo_pct')), 2)} … {fmt(_f(x.get('reduction_hi_pct')), 2)}",
             _f(x.get("fuel_economy_mpg")), _f(x.get("mpg_gain_pct")), _f(x.get("distance_vs_baseline_pct")),
             _f(x.get("power_limited_s")), _f(x.get("rms_error_kph")))
            for x in c.to_dict(orient="records")]
    return data_table(f"All variants over {cycle} (this campaign)",
                      ("variant", "label", "fuel [g]", "Δ [g]", "reduction [%]", "95 % band [%]",
                       "fuel economy [mi/gal]", "gain [%]", "distance vs baseline [%]", "power-limited [s]",
                       "speed RMS error [km/h]"), body,
                      (0, 0, 1, 1, 0, 0, 2, 2, 1, 1, 2), collapsed=cycle != study_cycle,
                      note="" if cycle == study_cycle else "The study ran FTP-72 only.")


def _amt_sensitivity(sens) -> Table | None:
    """The AMT section's table of what each assumption alone moves (None without rows)."""
    body = [(str(x["variant"]), str(x["label"]), f"{_f(x['sd']):.4g} {x['unit']}".strip(),
             _f(x["reduction_nominal_pct"]),
             _f(x["reduction_at_low_pct"]), _f(x["reduction_at_high_pct"]), _f(x["swing_pct"]),
             _f(x["mpg_gain_at_low_pct"]), _f(x["mpg_gain_at_high_pct"]), _f(x["sigmas_to_study"]))
            for x in sens.to_dict(orient="records")]
    if not body:
        return None
    return data_table(
        f"What each assumption alone moves ({sens['cycle'].iloc[0]}, its 2.5 and 97.5 % values)",
        ("variant", "assumption", "σ", "reduction [%]", "at 2.5 % [%]", "at 97.5 % [%]", "swing [%]",
         "mi/gal gain at 2.5 % [%]", "at 97.5 % [%]", "σ of it alone to the study's figure"), body,
        (0, 0, 0, 2, 2, 2, 2, 2, 2, 1), collapsed=True,
        note="Each assumption of the variant's or the baseline's gearbox moved alone, as the band draws it (per "
             "gearbox), the baseline run the same way where it is its gearbox; the widest swing first (figure "
             "tornado_*.png).")


def _amt_schedule(variant: str, d, sched) -> Table:
    """The AMT section's comparison of a variant's optimized schedule with the study's (configs/shift_schedules)."""
    up, down, up_rpm, down_rpm = {}, {}, {}, {}
    for x in d.to_dict(orient="records"):
        pair = (int(x["from_gear"]), int(x["to_gear"]))
        is_up = str(x["direction"]) == "up"
        (up if is_up else down)[pair] = {"value": _f(x["speed_kph"])}
        (up_rpm if is_up else down_rpm)[pair] = {"value": _f(x.get("engine_speed_from_rpm"))}
    rows = _pair_rows("up", up, sched.up_kph, {}, 2, "km/h") + _pair_rows("down", down, sched.down_kph, {},
                                                                          2, "km/h")
    if sched.up_rpm or sched.down_rpm:
        rows += _pair_rows("engine speed before up", {p: up_rpm[p] for p in up_rpm if p in sched.up_rpm},
                           sched.up_rpm, {}, 0, "rpm")
        rows += _pair_rows("engine speed before down",
                           {p: down_rpm[p] for p in down_rpm if p in sched.down_rpm}, sched.down_rpm, {}, 0,
                           "rpm")
    return comparison(f"Optimized schedule of {variant} against configs/shift_schedules/{sched.config}.toml", rows,
                      collapsed=True, note="The campaign optimizes on its own fitted road load and fuel map (§7.1).")


def _amt(inp: ReportInputs, study: StudyTables) -> Section:
    title = "AMT comparison (transmission variants, study §7, Figure 52)"
    keys = ("variants", "variant_schedules", "variant_sensitivity")
    got, missing = _present(inp, keys)
    tables, paragraphs = [], []
    if "variants" in got:
        art = got["variants"]
        t = art.table
        baseline = str(art.config.get("baseline") or study.baseline_variant)
        used_study = str(art.config.get("study") or "")
        if used_study and used_study != study.variant_study:
            paragraphs.append(f"The variants ran study {used_study}; the study figures are those of "
                              f"{study.variant_study}.")
        if art.meta.get("model"):
            paragraphs.append(f"Model: {art.meta['model']}.")
        for cycle in list(dict.fromkeys(t["cycle"].astype(str))):
            c = t[t["cycle"].astype(str) == cycle]
            if cycle == study.correlation_cycle:
                tables.append(_amt_study_cycle(cycle, c, baseline, study))
            tables.append(_amt_all_variants(cycle, c, study.correlation_cycle))
        paragraphs += [f"note recorded by variants: {n}" for n in art.meta.get("notes") or []]
    if "variant_sensitivity" in got:
        sens = _amt_sensitivity(got["variant_sensitivity"].table)
        if sens is not None:
            tables.append(sens)
    if "variant_schedules" in got:
        s = got["variant_schedules"].table
        for variant in [v for v in dict.fromkeys(s["variant"].astype(str)) if v in study.optimized_schedules]:
            tables.append(_amt_schedule(variant, s[s["variant"].astype(str) == variant],
                                        study.optimized_schedules[variant]))
    return Section("amt", title, _status(len(got), len(keys)), missing, tuple(paragraphs), tuple(tables),
                   _figures_under(inp, "sim/variants/"))


def _gallery(inp: ReportInputs, sections: Sequence[Section]) -> Section:
    """The figures no section shows (a stage's figure the report has no place for), so none is left out."""
    if not inp.figures:
        return Section("figures", "Other figures", MISSING, (f"no figure (no PNG under {inp.build_label}/)",))
    shown = {f for s in sections for f in s.figures}
    rest = tuple(f.path for f in inp.figures if f.path not in shown)
    text = (f"The PNGs under {inp.build_label}/ that no section above shows, sorted by path ({len(rest)} of "
            f"{len(inp.figures)})." if rest else f"Every PNG under {inp.build_label}/ is shown in its section "
            f"({len(inp.figures)} figures).")
    return Section("figures", "Other figures", PRESENT, (), (text,), (), rest)


def _short_list(items: Sequence[str], n: int = 3) -> str:
    items = list(items)
    return ", ".join(items[:n]) + (f" and {len(items) - n} more" if len(items) > n else "")


def _provenance(inp: ReportInputs, study: StudyTables) -> Section:
    tables = [data_table("Software", ("package", "version"), list(inp.software))]
    current: dict[str, set] = {}
    for a in inp.artifacts:
        current.setdefault(a.path.rsplit("/", 1)[-1], set()).add(a.sha256)
    for f in (*inp.raw_files, *inp.configs):
        if f.sha256:
            current.setdefault(f.path.rsplit("/", 1)[-1], set()).add(f.sha256)
    if inp.configs:
        tables.append(data_table("Configs", ("kind", "config", "SHA-256", "used by"),
                                 [(c.kind, c.path, c.sha256 or "missing", _short_list(c.used_by))
                                  for c in inp.configs]))
    recorded = {}
    for a in inp.artifacts:
        for s in a.sources:
            recorded.setdefault((str(s.get("file")), str(s.get("sha256"))), []).append(a.path)
    if inp.raw_files or inp.raw_note:
        by_name = {}
        for (name, sha), _ in recorded.items():
            by_name.setdefault(name, set()).add(sha)
        body = []
        for f in inp.raw_files:
            name = f.path.rsplit("/", 1)[-1]
            seen = by_name.get(name)
            check = ("missing" if f.sha256 is None else "not recorded by any artifact" if not seen else
                     "as recorded" if seen == {f.sha256} else
                     "differs from what " + ("an artifact" if len(seen) == 1 else "artifacts") + " recorded")
            body.append((f.path, f.size_bytes, f.sha256 or DASH, check))
        tables.append(data_table("Raw campaign files (the manifest and the files it names)",
                                 ("file", "bytes", "SHA-256", "check"), body, 0, note=inp.raw_note or ""))
    tables.append(data_table("Artifacts of the build", ("artifact", "schema", "fmtvproc version", "rows", "SHA-256"),
                             [(a.path, a.schema, a.version, a.rows, a.sha256) for a in inp.artifacts], 0,
                             collapsed=True))
    body, stale = [], []
    for (name, sha), users in sorted(recorded.items()):
        now = current.get(name)
        check = ("" if not now or len(now) > 1 else "current" if sha in now else
                 f"changed since (now {next(iter(now))[:12]}…)")
        if check.startswith("changed"):
            stale.append(f"{name} (recorded by {_short_list(sorted(set(users)))})")
        body.append((name, sha, f"{len(users)}: {_short_list(sorted(set(users)))}", check or DASH))
    tables.append(data_table("Inputs recorded in the artifacts (fmtvproc.sources)",
                             ("file", "SHA-256", "recorded by", "check against the file now"), body, 0,
                             collapsed=True, note="'check' compares a recorded hash with the build's, the campaign's "
                                                  "or the configs' file of that name, when there is exactly one."))
    paragraphs = [f"fmtvproc {dict(inp.software).get('fmtvproc', '')}; study figures from "
                  f"{inp.study_label} and the configs it reuses. SHA-256 of the files as they are "
                  "when the report is built."]
    if stale:
        paragraphs.append(f"Stale: {len(stale)} input(s) changed after an artifact that used them was written — "
                          f"{'; '.join(stale)}. Rerun the stages that wrote those artifacts.")
    return Section("provenance", "Provenance", PRESENT, (), tuple(paragraphs), tuple(tables))


SECTIONS = (("overview", _overview), ("models", _models), ("road_load", _road_load),
            ("coastdown_times", _coastdown_times),
            ("fuel_economy", _fuel_economy), ("bsfc", _bsfc), ("shifts", _shifts), ("converter", _converter),
            ("simulations", _simulations),
            ("gap", _gap), ("amt", _amt))
_SECTION_TABLES = {"road_load": ("roadload", "roadload_runs", "anemometer"), "coastdown_times": ("coastdown_check",),
                   "fuel_economy": ("fuel_economy",), "bsfc": ("bsfc_fit", "bsfc_map"),
                   "shifts": ("shift_schedule",), "converter": ("converter", "driveline"),
                   "gap": ("gap_per_test", "gap_accepted", "gap_windows"),
                   "amt": ("variants", "variant_schedules", "variant_sensitivity")}


def _options(inp: ReportInputs, key: str) -> str | None:
    """What the section's artifacts were made with (their ``fmtvproc.config``: the stage's options and the configs
    it read), so a result of other options than the pipeline's is never shown as if it were the pipeline's."""
    found: dict = {}
    for k in _SECTION_TABLES.get(key, ()):
        art = inp.tables.get(k)
        for name, value in (getattr(art, "config", None) or {}).items():
            if value is None or isinstance(value, str | int | float | bool):
                found.setdefault(name, value)
            elif isinstance(value, list) and len(value) <= 8 and all(isinstance(v, str | int | float) for v in value):
                found.setdefault(name, ", ".join(str(v) for v in value) or DASH)
    if not found:
        return None
    return "Made with: " + "; ".join(f"{name} = {DASH if v is None else v}" for name, v in found.items()) + "."


def build_report(inp: ReportInputs, study: StudyTables, version: str) -> Report:
    """The report's sections from the campaign's artifacts and the study's figures.

    A section whose artifacts are missing says which and what to run; an artifact whose content does not fit
    (a column or metadata key missing, a wrong type) raises :class:`InputDataError` naming it."""
    sections = []
    for key, builder in SECTIONS:
        try:
            section = builder(inp, study)
            made_with = _options(inp, key)
            sections.append(replace(section, paragraphs=(*section.paragraphs, made_with)) if made_with else section)
        except (KeyError, TypeError, ValueError, IndexError, AttributeError) as exc:
            names = [f"{inp.build_label}/{TABLES[k][0]}" for k in _SECTION_TABLES.get(key, ()) if k in inp.tables]
            where = names[0] if len(names) == 1 else None
            files = "" if where else f" in {', '.join(names) or inp.build_label}"
            raise InputDataError(f"unexpected content{files}: {type(exc).__name__}: {exc}", path=where,
                                 hint=f"rerun the stage that writes it ({key.replace('_', ' ')} section)") from exc
    sections.append(_gallery(inp, sections))
    sections.append(_provenance(inp, study))
    return Report(title=f"fmtvproc report: {inp.campaign}", campaign=inp.campaign, build_label=inp.build_label,
                  version=version, sections=tuple(sections), figures=inp.figures,
                  figure_link_prefix=inp.figure_link_prefix)
