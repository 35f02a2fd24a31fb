"""The study's published figures for the report (``configs/report/<name>.toml``, docs/report.md).

A report config carries the figures no other config holds (coast-down times, fuel-economy statistics, the BSFC
filter's row counts and fit statistics, the correlation and the AMT gains), each ``{ value = …, source = "study
§…" }``, and names in ``[reuse]`` the configs that already carry the rest: the vehicle (study §6.1 road load),
the measured and the optimized shift schedules (study §4.4, Figures 37-50) and the variant study (Figures 44/52
fuel). Loading resolves all of them into one :class:`StudyTables`, whose every value keeps its source text, so the
report never reads the study at run time.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType

from fmtvproc.config.registry import resolve
from fmtvproc.config.shift_schedule import ShiftSchedule, load_shift_schedule
from fmtvproc.config.toml_node import Node
from fmtvproc.config.transmission import load_transmission
from fmtvproc.config.variants import load_variant_study
from fmtvproc.config.vehicle import load_vehicle

_DATE = re.compile(r"^\d{4}-\d\d-\d\d$")


@dataclass(frozen=True)
class StudyValue:
    """One published figure: the value as printed (number, text or tuple) and where it comes from; ``printed``
    is False for a value the report computes from printed ones (a mean, a ratio)."""

    value: object
    source: str
    printed: bool = True


@dataclass(frozen=True)
class CoastdownDay:
    """One of the study's coast-down comparison tables (Figures 24/25): times from 90 to 20 km/h per run."""

    date: str  # YYYY-MM-DD
    runs: tuple[str, ...]
    experimental_s: tuple[float, ...]  # [s]
    analytical_s: tuple[float, ...]  # [s], simulated in still air (study §6.1 "ideal environmental conditions")
    analytical_average_s: float  # [s], the printed average row
    runs_source: str
    source: str  # of the experimental column
    analytical_source: str
    average_source: str


@dataclass(frozen=True)
class StudySchedule:
    """A study schedule as a config carries it: speeds [km/h] and the printed rpm column [rpm], each sourced."""

    config: str
    up_kph: MappingProxyType  # (g, g+1) -> StudyValue
    down_kph: MappingProxyType  # (g+1, g) -> StudyValue
    up_rpm: MappingProxyType  # (g, g+1) -> StudyValue (empty when the figure prints no rpm)
    down_rpm: MappingProxyType
    printed_up_kph: MappingProxyType  # the [as_printed] table where the config reads the figure otherwise
    printed_down_kph: MappingProxyType


@dataclass(frozen=True, eq=False)
class StudyTables:
    """Everything the report sets beside a campaign, resolved from the report config and the configs it reuses.

    ``values`` maps a dotted key (``"fuel_economy.mean_mpg"``, ``"road_load.f0_n"``) to its :class:`StudyValue`;
    the variant study's figures are ``variants.<name>.fuel_g``. ``configs`` lists every config file read, for the
    report's provenance.
    """

    name: str
    description: str
    values: MappingProxyType
    coastdown_days: tuple[CoastdownDay, ...]
    measured_schedule: StudySchedule
    optimized_schedules: MappingProxyType  # variant name -> StudySchedule
    variant_study: str
    baseline_variant: str
    variant_labels: MappingProxyType  # variant name -> label
    simulations: MappingProxyType  # (model, cycle) -> variant name
    correlation_variant: str
    correlation_cycle: str  # the cycle of the study's correlation and variant figures
    configs: tuple[tuple[str, Path], ...]  # (kind, file)
    path: Path
    provenance: MappingProxyType  # dotted key -> Origin, of this file's own values (fmtvproc config show)

    def get(self, key: str) -> StudyValue | None:
        return self.values.get(key)


def _origin_text(root: Node, dotted: str) -> str:
    origin = root.provenance[dotted]
    return origin.text if origin.kind == "source" else f"assumed: {origin.text}"


def _schedule(sched: ShiftSchedule, printed: ShiftSchedule | None) -> StudySchedule:
    prov = sched.provenance

    def text(table: str, a: int, b: int) -> str:
        origin = prov.get(f"{table}.{a}-{b}")
        return "" if origin is None else (origin.text if origin.kind == "source" else f"assumed: {origin.text}")

    def values(speeds, table):
        return MappingProxyType({pair: StudyValue(v, text(table, *pair)) for pair, v in sorted(speeds.items())})

    diff_up = {p: v for p, v in (printed.up_kph.items() if printed else ()) if sched.up_kph.get(p) != v}
    diff_down = {p: v for p, v in (printed.down_kph.items() if printed else ()) if sched.down_kph.get(p) != v}
    return StudySchedule(config=sched.name, up_kph=values(sched.up_kph, "up_kph"),
                         down_kph=values(sched.down_kph, "down_kph"),
                         up_rpm=values(sched.printed_up_rpm, "printed_rpm.up"),
                         down_rpm=values(sched.printed_down_rpm, "printed_rpm.down"),
                         printed_up_kph=MappingProxyType(dict(sorted(diff_up.items()))),
                         printed_down_kph=MappingProxyType(dict(sorted(diff_down.items()))))


def _names(node: Node) -> dict[str, str]:
    out = {}
    for key in node.data_keys():
        out[key] = node.string(key)
    return out


def _reused(reuse: Node, values: dict, configs: list) -> tuple:
    """The configs a report config's ``[reuse]`` names: the study's values they carry go into ``values`` (with
    their sources), their files into ``configs``; returns (the measured schedule, as printed or None, the variant
    study, its labels by variant, the optimized schedules by variant, the simulations by (model, cycle))."""
    vehicle = load_vehicle(reuse.string("vehicle"))
    configs.append(("vehicles", vehicle.path))
    for key, attr in (("f0_n", "road_load_f0_n"), ("f1_n_per_kph", "road_load_f1_n_per_kph"),
                      ("f2_n_per_kph2", "road_load_f2_n_per_kph2")):
        origin = vehicle.provenance[f"road_load.{key}"]
        values[f"road_load.{key}"] = StudyValue(getattr(vehicle, attr), origin.text)

    # the vehicle's converter as the study names it (study §3.1 stall ratio, §5.2.2 lock-up speed)
    box = load_transmission(vehicle.transmission)
    if box.torque_converter is not None:
        configs.append(("transmissions", box.path))
        for key in ("stall_torque_ratio", "lockup_speed_kph"):
            origin = box.provenance[f"torque_converter.{key}"]
            values[f"converter.{key}"] = StudyValue(getattr(box.torque_converter, key), origin.text)

    measured_name = reuse.string("measured_schedule")
    measured = load_shift_schedule(measured_name)
    printed = load_shift_schedule(measured_name, as_printed=True) if _has_as_printed(measured.path) else None
    configs.append(("shift_schedules", measured.path))

    study = load_variant_study(reuse.string("variant_study"))
    configs.append(("variants", study.path))
    labels = {}
    for i, v in enumerate(study.variants):
        labels[v.name] = v.label
        if v.study_fuel_g is not None:
            origin = study.provenance[f"variant[{i}].study_fuel_g"]
            values[f"variants.{v.name}.fuel_g"] = StudyValue(v.study_fuel_g, origin.text)
    variant_names = set(labels)

    optimized = {}
    opt_node = reuse.child("optimized_schedules")
    for variant, sched_name in _names(opt_node).items():
        if variant not in variant_names:
            opt_node.error(variant, f"names no variant of {study.name}", hint=f"use one of {', '.join(sorted(labels))}")
        sched = load_shift_schedule(sched_name)
        configs.append(("shift_schedules", sched.path))
        optimized[variant] = _schedule(sched, None)

    simulations = {}
    sims = reuse.child("simulations")
    for cycle in sims.data_keys():
        for model, variant in _names(sims.child(cycle)).items():
            if variant not in variant_names:
                sims.error(f"{cycle}.{model}", f"names no variant of {study.name}",
                           hint=f"use one of {', '.join(sorted(labels))}")
            simulations[(model, cycle)] = variant
    return measured, printed, study, labels, optimized, simulations


def _coastdown_days(cd: Node, root: Node) -> list[CoastdownDay]:
    """The study's coast-down times per day (``[[coastdown.day]]``), each date once."""
    days = []
    for node in cd.children("day"):
        date = node.string("date")
        if not _DATE.match(date):
            node.error("date", f"must be a date YYYY-MM-DD, got {date!r}")
        runs = node.strings("runs")
        exp = node.numbers("experimental_s", length=len(runs), positive=True)
        anl = node.numbers("analytical_s", length=len(runs), positive=True)
        avg = node.number("analytical_average_s", positive=True)
        days.append(CoastdownDay(date=date, runs=runs, experimental_s=exp, analytical_s=anl,
                                 analytical_average_s=avg,
                                 runs_source=_origin_text(root, node.key_path("runs")),
                                 source=_origin_text(root, node.key_path("experimental_s")),
                                 analytical_source=_origin_text(root, node.key_path("analytical_s")),
                                 average_source=_origin_text(root, node.key_path("analytical_average_s"))))
    if len({d.date for d in days}) != len(days):
        cd.error("day", "a date repeats", hint="give each day once")
    return days


def load_study_tables(ref: str | Path = "study_tables") -> StudyTables:
    """Load a report config and the configs its ``[reuse]`` names; every error names the file and the key."""
    path = resolve("report", ref)
    root = Node.from_file(path)
    values: dict[str, StudyValue] = {}
    configs: list[tuple[str, Path]] = [("report", path)]

    def put(node: Node, key: str, kind: str = "number", **checks) -> None:
        dotted = node.key_path(key)
        if kind == "number":
            v = node.number(key, **checks)
        elif kind == "numbers":
            v = node.numbers(key, **checks)
        elif kind == "string":
            v = node.string(key, sourced=True)
        else:
            v = node.strings(key)
        values[dotted] = StudyValue(v, _origin_text(root, dotted))

    name = root.string("name")
    description = root.string("description")
    reuse = root.child("reuse")

    # -- reused configs ------------------------------------------------------------------------------------------
    measured, printed, study, labels, optimized, simulations = _reused(reuse, values, configs)
    variant_names = set(labels)

    # -- the report's own figures --------------------------------------------------------------------------------
    rl = root.child("road_load")
    put(rl, "effective_mass_kg", positive=True)
    put(rl, "min_runs_per_day", integer=True, min=1)

    cd = root.child("coastdown")
    put(cd, "window_hi_kph", positive=True)
    put(cd, "window_lo_kph", positive=True)
    days = _coastdown_days(cd, root)

    fe = root.child("fuel_economy")
    for key in ("tests", "without_outlier_tests"):
        put(fe, key, integer=True, min=2)
    for key in ("mean_mpg", "min_mpg", "max_mpg", "std_mpg", "cov_pct", "without_outlier_mean_mpg",
                "without_outlier_std_mpg", "without_outlier_cov_pct"):
        put(fe, key, positive=True)
    put(fe, "outlier_test", "string")

    bs = root.child("bsfc")
    for key in ("rows_combined", "rows_after_torque_rate", "rows_after_min_torque", "rows_after_max_speed",
                "derivative_decimals", "terms"):
        put(bs, key, integer=True, min=1)
    for key in ("kept_pct", "torque_rate_cutoff_as_printed", "min_torque_pct", "max_speed_kph", "r_squared_pct",
                "r_squared_adj_pct", "s_kgph"):
        put(bs, key, positive=True)
    steps = [values[f"bsfc.{k}"].value for k in ("rows_combined", "rows_after_torque_rate", "rows_after_min_torque",
                                                  "rows_after_max_speed")]
    if any(b > a for a, b in zip(steps, steps[1:], strict=False)):
        bs.error("rows_after_torque_rate", f"the filter's row counts must not grow from step to step: {steps}")

    sh = root.child("shifts")
    put(sh, "source_test", "string")
    put(sh, "skipped", "strings")

    co = root.child("correlation")
    correlation_cycle = co.string("cycle")
    model_variant = co.string("model_variant")
    if f"variants.{model_variant}.fuel_g" not in values:
        co.error("model_variant", f"names no variant of {study.name} with a study_fuel_g",
                 hint="name the variant whose study_fuel_g is the study's baseline model")
    for key in ("experimental_fuel_g", "model_mpg", "end_of_cycle_difference_g"):
        put(co, key, positive=True)
    put(co, "unresolved_window_s", "numbers", length=2, increasing=True, min=0)
    put(co, "accepted_effects", "string")

    amt = root.child("amt")
    put(amt, "average_reduction_base_axle_pct", positive=True)
    put(amt, "average_reduction_revised_fd_pct", positive=True)
    gains = amt.child("mpg_gain_mpg")
    for variant in gains.data_keys():
        if variant not in variant_names:
            gains.error(variant, f"names no variant of {study.name}", hint=f"use one of {', '.join(sorted(labels))}")
        put(gains, variant, positive=True)

    root.finish()
    return StudyTables(
        name=name, description=description, values=MappingProxyType(values), coastdown_days=tuple(days),
        measured_schedule=_schedule(measured, printed), optimized_schedules=MappingProxyType(optimized),
        variant_study=study.name, baseline_variant=study.baseline, variant_labels=MappingProxyType(labels),
        simulations=MappingProxyType(simulations), correlation_variant=model_variant,
        correlation_cycle=correlation_cycle, configs=tuple(dict.fromkeys(configs)), path=path,
        provenance=MappingProxyType(root.provenance))


def _has_as_printed(path: Path) -> bool:
    node = Node.from_file(path)
    return node.has("as_printed")
