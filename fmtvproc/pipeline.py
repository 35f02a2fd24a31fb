"""The whole-campaign pipeline as a graph of steps (docs/contract.md §1): what each step reads, what it writes, and the
``fmtvproc`` command that makes it.

One graph drives both ways of running a campaign: ``make all`` includes it rendered as make rules
(:func:`makefile`), each step's command; ``fmtvproc batch`` calls on dask the stage function each command calls
(:mod:`fmtvproc.batch`, ``fmtvproc.stages.<stage>.run`` with the step's options). The same stage on the same
inputs gives the same bytes (docs/contract.md §1), so the two ways give the same artifacts.

Every target is an artifact. A decode step per test: touching one recording re-decodes that test and then the
stages that read it, nothing else. The parameter stages read the tests of their kind; ``converter`` (a gearbox
with a torque converter) reads the drive cycles, the coast-downs and the road load; ``simulate`` reads configs
only; ``gap`` reads the parameters, ``variants`` the parameters and the gap's accepted effects; ``report`` reads
everything. Figures are side outputs of the step that draws them; the Parquet tables are what a step is judged by.
"""

from __future__ import annotations

import os
import re
import shlex
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

from fmtvproc.config import load_transmission, load_vehicle
from fmtvproc.config.registry import available, configs_root, resolve
from fmtvproc.decode.manifest import Manifest
from fmtvproc.errors import UsageError
from fmtvproc.j1939 import resolve_dbc
from fmtvproc.paths import CampaignPaths
from fmtvproc.stages.simulate import SIMULATE_CYCLE

#: the tables each stage writes (docs/contract.md §1), in the stage's folder
COASTDOWN_TABLES = ("roadload_runs", "roadload", "anemometer", "coastdown_check")
BSFC_TABLES = ("bsfc_fit", "bsfc_map")
SHIFTS_TABLES = ("shift_schedule", "shift_events")
CONVERTER_TABLES = ("converter", "driveline")
GAP_TABLES = ("candidates", "accepted", "gap_per_test", "regions", "windows")
VARIANTS_TABLES = ("variants", "variants_schedules", "variants_optimizer", "variants_optimizer_curves",
                   "variants_readings", "variants_draws", "variants_sensitivity")
REPORT_FILES = ("index.html", "summary.md")
#: characters make cannot carry in a target or prerequisite name
_MAKE_UNSAFE = re.compile(r"[\s:#$%=;\\*?\[\]'\"|&<>()`]")


@dataclass(frozen=True)
class Step:
    """One command of a campaign's pipeline.

    name : unique within the campaign, ``<stage>`` or ``<stage>/<test or model>``.
    stage : the docs/contract.md §5 command (``decode``, ``coastdown``, ...), and its ``fmtvproc.stages`` module.
    options : the settings the step gives its stage other than its defaults, (name, value) pairs: the keywords of
        the stage module's ``run`` (what ``fmtvproc batch`` calls) and, as ``--name value``, of its command.
    args : the ``fmtvproc`` arguments, global options first (what ``make all`` runs): made from ``options``.
    inputs : files the command reads (raw data, configs, artifacts of earlier steps), as paths from the working
        folder.
    outputs : the artifacts it writes and is judged by.
    after : names of the steps whose outputs are among the inputs.
    """

    name: str
    stage: str
    options: tuple[tuple[str, object], ...]
    args: tuple[str, ...]
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    after: tuple[str, ...]


@dataclass(frozen=True)
class Plan:
    """A campaign's steps in an order that runs each after what it needs."""

    campaign: str
    ref: str
    manifest: str
    configs: tuple[str, ...]
    steps: tuple[Step, ...]

    def step(self, name: str) -> Step:
        return next(s for s in self.steps if s.name == name)

    @property
    def outputs(self) -> tuple[str, ...]:
        return tuple(o for s in self.steps for o in s.outputs)


def _rel(path: str | os.PathLike, root: Path) -> str:
    """A path as written in the plan: relative to the working folder when inside it, else absolute."""
    p = Path(os.path.abspath(path))
    try:
        return p.relative_to(root).as_posix()
    except ValueError:
        return p.as_posix()


def command_args(stage: str, options: Iterable[tuple[str, object]]) -> tuple[str, ...]:
    """The command of a stage with these options: a true flag as ``--name``, a list as ``--name v`` per item,
    anything else as ``--name value`` (underscores as hyphens)."""
    args = [stage]
    for name, value in options:
        flag = "--" + name.replace("_", "-")
        if value is True:
            args.append(flag)
        elif isinstance(value, (list, tuple)):
            for v in value:
                args += [flag, str(v)]
        else:
            args += [flag, str(value)]
    return tuple(args)


def config_files(root: Path) -> tuple[str, ...]:
    """Every file of the configs folder (what a parameter or simulation stage may read), sorted."""
    folder = configs_root()
    return tuple(sorted(_rel(p, root) for p in folder.rglob("*") if p.is_file() and not p.name.startswith(".")))


def plan(manifest: Manifest, ref: str, paths: CampaignPaths, *, root: Path | None = None,
         models: Sequence[str] | None = None) -> Plan:
    """The steps of one campaign.

    Parameters
    ----------
    manifest : the campaign's loaded manifest.toml.
    ref : the campaign as the commands are given it (``--campaign``): a name under sample_logs/ or a folder.
    paths : where the campaign's artifacts go.
    root : the working folder the commands run in (default: the current one).
    models : the models ``simulate`` runs (default: every config under configs/models/).
    """
    root = Path(os.path.abspath(root or Path.cwd()))
    build = paths.build_dir
    glob_args = ("--campaign", ref)
    configs = config_files(root)
    vehicle = load_vehicle(manifest.vehicle)
    decode_configs = tuple(_rel(p, root) for p in (
        resolve_dbc(manifest.dbc), vehicle.path, resolve("engines", vehicle.engine),
        resolve("tracks", manifest.track)))
    manifest_path = _rel(manifest.path, root)

    def out(stage: str, names: Iterable[str], suffix: str = ".parquet") -> tuple[str, ...]:
        return tuple(_rel(build / stage / f"{n}{suffix}", root) for n in names)

    steps: list[Step] = []
    made_by: dict[str, str] = {}  # artifact -> the step that writes it
    decoded: dict[str, list[str]] = {"coastdown": [], "drive_cycle": []}
    raw_files: list[str] = [manifest_path]
    for test in manifest.tests:
        own = tuple(_rel(p, root) for p in (test.can_log, test.lapdaq, test.weather) if p is not None)
        raw_files += [f for f in own if f not in raw_files]
        target = out("decoded", [test.id])
        options = (("csv", True), ("tests", (test.id,)))
        steps.append(Step(name=f"decode/{test.id}", stage="decode", options=options,
                          args=(*glob_args, *command_args("decode", options)),
                          inputs=(*own, manifest_path, *decode_configs), outputs=target, after=()))
        made_by[target[0]] = steps[-1].name
        decoded.setdefault(test.kind, []).append(target[0])

    def add(name: str, stage: str, options: tuple, inputs: Sequence[str], outputs: tuple[str, ...]) -> None:
        inputs = tuple(dict.fromkeys(inputs))
        after = tuple(dict.fromkeys(made_by[f] for f in inputs if f in made_by))
        steps.append(Step(name=name, stage=stage, options=options, args=(*glob_args, *command_args(stage, options)),
                          inputs=inputs, outputs=outputs, after=after))
        made_by.update(dict.fromkeys(outputs, name))

    runs, cycles = decoded["coastdown"], decoded["drive_cycle"]
    roadload = out("params", COASTDOWN_TABLES)
    fuel_map, schedule = out("params", BSFC_TABLES), out("params", SHIFTS_TABLES)
    if runs:
        add("coastdown", "coastdown", (), [*runs, *configs], roadload)
    if cycles:
        add("bsfc", "bsfc", (), [*cycles, *configs], fuel_map)
        add("shifts", "shifts", (), [*cycles, *configs], schedule)
        add("economy", "economy", (), [*cycles, *configs], out("params", ["fuel_economy"]))
    for model in (models if models is not None else available("models")):
        add(f"simulate/{model}", "simulate", (("model", model), ("cycle", SIMULATE_CYCLE)), configs,
            out("sim", [f"{model}_{SIMULATE_CYCLE}"]))
    if runs and cycles:
        fitted = [*roadload, *fuel_map, *schedule]
        converter: tuple[str, ...] = ()
        if load_transmission(vehicle.transmission).torque_converter is not None:
            # the converter from the drive cycles, through the road load; the coast-downs for the neutral idle
            converter = out("params", CONVERTER_TABLES)
            add("converter", "converter", (), [*cycles, *runs, *roadload, *configs], converter)
        # the gap and the variants take the fitted converter curve where the converter stage runs
        add("gap", "gap", (), [*cycles, *fitted, *converter, *configs], out("gap", GAP_TABLES))
        # the variants run on the model the gap correlated (its accepted vehicle effects)
        add("variants", "variants", (), [*fitted, *converter, *out("gap", ["accepted"]), *configs],
            out("sim", VARIANTS_TABLES))
    add("report", "report", (), [*raw_files, *made_by, *configs], out("report", REPORT_FILES, suffix=""))
    return Plan(campaign=paths.name, ref=ref, manifest=manifest_path, configs=configs, steps=tuple(steps))


def _make_name(path: str, plan_: Plan) -> str:
    if _MAKE_UNSAFE.search(path):
        raise UsageError(f"make cannot track the path '{path}' (spaces or special characters)",
                         path=plan_.manifest, hint="rename the file or folder, or run the campaign with "
                                                   "fmtvproc batch")
    return path


def makefile(plan_: Plan, *, command: str = "$(FMTVPROC)") -> str:
    """The plan as GNU make rules (make 4.3 or newer: a step's outputs are one grouped target).

    Defines ``<stage>`` targets (``decode``, ``coastdown``, ...) for the campaign's steps of that stage, and
    ``PIPELINE_OUTPUTS`` with every artifact; the config files are one variable to keep the rules short."""
    configs = plan_.configs
    lines = [f"# the steps of campaign {plan_.campaign}, written by `fmtvproc batch --makefile` from "
             f"{plan_.manifest} (do not edit: it is remade when the manifest changes)",
             "", "PIPELINE_CONFIGS := \\"]
    lines += [f"  {_make_name(c, plan_)} \\" for c in configs] + [""]
    stages: dict[str, list[str]] = {}
    for step in plan_.steps:
        outputs = [_make_name(o, plan_) for o in step.outputs]
        uses_configs = set(configs) <= set(step.inputs)
        inputs = [i for i in step.inputs if not (uses_configs and i in configs)]
        prereqs = " ".join([*(_make_name(i, plan_) for i in inputs), *(["$(PIPELINE_CONFIGS)"] if uses_configs
                                                                       else [])])
        lines += [f"# {step.name}", f"{' '.join(outputs)} &: {prereqs}",
                  f"\t{command} {' '.join(shlex.quote(a) for a in step.args)}", ""]
        stages.setdefault(step.stage, []).extend(outputs)
    lines.append(f".PHONY: {' '.join(stages)}")
    for stage, outputs in stages.items():
        lines.append(f"{stage}: {' '.join(outputs)}")
    lines += ["", f"PIPELINE_OUTPUTS := {' '.join(plan_.outputs)}", ""]
    return "\n".join(lines)
