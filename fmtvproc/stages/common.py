"""What several stages share: the campaign a set of decoded tables belongs to, its analysis model, its fitted
parameters, and the files a stage could not use (issue 20: below the CLI, so that stages run from Python)."""

from __future__ import annotations

import glob
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from fmtvproc.errors import UsageError
from fmtvproc.paths import CampaignPaths

if TYPE_CHECKING:
    from fmtvproc.sim.fitted import CampaignParams

#: a stage's warnings go to this: the CLI prints them, Python may collect them
Warn = Callable[[str], None]


def ignore(_message: str) -> None:
    """The default ``warn`` of a stage called from Python: a caller that wants the warnings passes its own."""


class FileErrors:
    """The files a stage reading many could not use: one bad file does not stop the others (each is a warning),
    but when none was usable the first one's error is the stage's error, so a single bad file gives one error
    line, not a warning and a vaguer error."""

    def __init__(self, warn: Warn = ignore) -> None:
        self.errors: list = []
        self.warn = warn

    def add(self, exc, path=None) -> None:
        """Keep ``exc``, naming ``path`` (the file being read) when the error itself names none."""
        if exc.path is None and path is not None:
            exc.path = str(path)
        self.errors.append(exc)

    def report(self, used: list) -> None:
        """Warn of the skipped files; raise the first file's error when ``used`` is empty."""
        first = self.errors[0] if self.errors and not used else None
        for exc in self.errors:
            if exc is not first:
                self.warn(exc.message())
        if first is not None:
            raise first


def one_campaign(configs: list[dict], files: list[Path]) -> dict:
    """What the decoded tables say of their campaign (``campaign``, ``vehicle``, ``track``, ``model``: the values
    all of them that carry one agree on); tables of two campaigns are a usage error."""
    found: dict = {}
    for cfg, f in zip(configs, files, strict=True):
        for key in ("campaign", "vehicle", "track", "model"):
            value = cfg.get(key)
            if value is None:
                continue
            first = found.setdefault(key, (value, f))
            if first[0] != value:
                raise UsageError(f"{f.name} is of {key} '{value}', {first[1].name} of '{first[0]}'",
                                 hint="give the tables of one campaign")
    return {k: v for k, (v, _) in found.items()}


def fitted_inputs(params_dir: Path, fitted: bool, warn: Warn = ignore
                  ) -> tuple[CampaignParams | None, dict, list[Path]]:
    """The campaign's fitted road load and fuel map (when ``fitted``; with its converter curve where the converter
    stage ran) and its measured schedules by transmission name, with the files read. A missing measured schedule
    is a warning, not an error."""
    from fmtvproc import artifacts
    from fmtvproc.config import load_transmission
    from fmtvproc.fitted_io import read_campaign_params, schedule_from_artifact

    campaign = read_campaign_params(params_dir) if fitted else None
    sources = list(campaign.sources) if campaign else []
    measured = {}
    path = params_dir / "shift_schedule.parquet"
    if path.is_file():
        art = artifacts.read_table(path, schema="shift_schedule",
                                   required=("direction", "from_gear", "to_gear", "speed_kph"))
        name = art.config.get("transmission")
        if name:
            measured[name] = schedule_from_artifact(art, load_transmission(name).n_gears, name)
            sources.append(path)
    else:
        warn(f"{path}: no measured shift schedule (run fmtvproc shifts); models keep their own schedules")
    return campaign, measured, sources


def correlated_inputs(campaign: CampaignParams | None, gap_dir: Path, correlated: bool,
                      warn: Warn = ignore) -> CampaignParams | None:
    """The fitted parameters with the gap stage's accepted vehicle effects when ``correlated`` (a missing gap
    result is a warning: the fitted model runs uncorrelated)."""
    from fmtvproc.fitted_io import read_correlation

    if not correlated or campaign is None:
        return campaign
    path = gap_dir / "accepted.parquet"
    if not path.is_file():
        warn(f"{path}: no gap result (run fmtvproc gap): the fitted model runs without the truck's own effects")
        return campaign
    return campaign.correlated_by(read_correlation(path), path)


def analysis_model(option: str | None, identity: dict) -> tuple[str, bool]:
    """The analysis model of a stage, and whether it is the option's rather than the campaign's own: ``--model``
    when given; else the model the manifest names (``[campaign] model``, carried by the decoded tables); else the
    one model config of the tables' vehicle with its own gearbox (``fmtvproc.sim.model.model_for_vehicle``)."""
    from fmtvproc.sim.model import model_for_vehicle

    own = identity.get("model")
    if own is None and "vehicle" in identity:
        try:
            own = model_for_vehicle(identity["vehicle"])
        except UsageError:
            if option is None:
                raise
    if option is None:
        if own is None:
            raise UsageError("the decoded tables name no vehicle, so the analysis model is unknown",
                             hint="give --model (a config under configs/models)")
        return own, False
    return option, option != own


def decoded_files(inputs: list[str] | None, paths: CampaignPaths, folder: str = "decoded") -> list[Path]:
    """The files the patterns name (default: the campaign's decoded tables); none is a usage error."""
    files = [Path(f) for item in (inputs or [str(paths.stage_dir(folder) / "*.parquet")])
             for f in sorted(glob.glob(item))]
    if not files:
        raise UsageError(f"no {'decoded table' if folder == 'decoded' else 'run'} found",
                         hint="run fmtvproc decode first, or give the tables")
    return files


@dataclass(frozen=True)
class StageInputs:
    """A stage's input tables and the build folder they belong to: a stage writes its results into the build
    folder of the campaign it read (``build/<campaign>/decoded/x.parquet`` -> ``build/<campaign>/params``), never
    into the default campaign's, and only when it read that folder's whole set (a result of some of a campaign's
    tests must not replace the campaign's own)."""

    files: list[Path]
    build: Path | None  # the folder above decoded/ (or runs/); None when the tables are elsewhere or mixed
    whole: bool  # the build folder's every table was given

    def campaign(self, configs: list[dict], used: list[Path], output: Path) -> str:
        """The campaign of the tables used (:func:`one_campaign`), or where they do not carry it, their build
        folder's name (or the output's parent's)."""
        return one_campaign(configs, used).get("campaign") or (self.build or Path(os.path.abspath(output)).parent).name

    def output(self, out: Path | None, stage: str, *, option: str | None = None) -> Path:
        """``out``, else the build folder's ``stage`` folder; refused (UsageError) when the folder is unknown, or
        when part of a campaign's tables, or an ``option`` that changes the result (``--no-fitted``, ``--test``),
        would replace the results the campaign's pipeline wrote there."""
        if out is not None:
            return out
        if self.build is None:
            raise UsageError("the tables are not all in one build folder's decoded/ or runs/",
                             hint=f"give --out DIR for the {stage} results")
        target = self.build / stage
        if not self.whole:
            raise UsageError(f"{len(self.files)} of the tables in {self.files[0].parent} given: their results would "
                             f"replace those of the whole campaign in {target}",
                             hint="give --out DIR to write them elsewhere")
        return default_output(None, target, option)


def changed_options(*given: tuple[str, bool]) -> str | None:
    """The options that change a stage's result, from (option, given-other-than-the-pipeline's) pairs, as one
    text for :meth:`StageInputs.output` and :func:`default_output` (None: the pipeline's own options)."""
    return ", ".join(name for name, changed in given if changed) or None


def default_output(out: Path | None, target: Path, option: str | None) -> Path:
    """``out``, else ``target`` (the folder the campaign's pipeline writes), refused when an ``option`` that
    changes the result (``--no-fitted``, ``--draws``, ...) was given: such results go where the user says, never
    over the pipeline's own, which make and batch would then take as current."""
    if out is not None:
        return out
    if option:
        raise UsageError(f"{option}: its results would replace the campaign's own in {target}",
                         hint="give --out DIR to write them elsewhere")
    return target


def stage_inputs(inputs: list[str] | None, paths: CampaignPaths, folder: str = "decoded") -> StageInputs:
    """The tables the patterns name (default: the campaign's ``folder`` tables) and their build folder."""
    return inputs_of(decoded_files(inputs, paths, folder), folder)


def inputs_of(files: list[Path], folder: str) -> StageInputs:
    """``files`` with their build folder: the one above ``folder`` (decoded or runs) when they all lie in it."""
    parents = {os.path.abspath(f.parent) for f in files}
    if len(parents) != 1 or Path(next(iter(parents))).name != folder:
        return StageInputs(files, None, False)
    parent = Path(next(iter(parents)))
    every = {os.path.abspath(p) for p in parent.glob("*.parquet")}
    return StageInputs(files, files[0].parent.parent, every == {os.path.abspath(f) for f in files})
