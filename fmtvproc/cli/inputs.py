"""What several commands read the same way: decoded tables by glob, a campaign's fitted parameters and the
gap stage's correlation."""

from __future__ import annotations

import glob
import os
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from fmtvproc.cli.output import warn
from fmtvproc.errors import UsageError
from fmtvproc.paths import CampaignPaths
from fmtvproc.stages import common as C

if TYPE_CHECKING:
    from fmtvproc.sim.fitted import CampaignParams

FittedOption = Annotated[bool, typer.Option("--fitted/--no-fitted", help="use the campaign's fitted road load, "
                                            "fuel map and measured schedule (params/) instead of the configs'")]
ParamsOption = Annotated[Path | None, typer.Option("--params", help="the parameter stages' folder (default "
                                                   "build/<campaign>/params)")]
WorkersOption = Annotated[int, typer.Option("--workers", help="threads for the independent runs")]
CorrelatedOption = Annotated[bool, typer.Option("--correlated/--no-correlated", help="add the truck's own effects "
                                                "the gap stage accepted (accessory, payload, speed limiter, fuel "
                                                "cut-off, lock-up; gap/accepted.parquet) to the fitted model")]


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


def fitted_inputs(params_dir: Path, fitted: bool) -> tuple[CampaignParams | None, dict, list[Path]]:
    """``fmtvproc.stages.common.fitted_inputs`` with its warnings printed."""
    return C.fitted_inputs(params_dir, fitted, warn)


def correlated_inputs(campaign: CampaignParams | None, gap_dir: Path, correlated: bool) -> CampaignParams | None:
    """``fmtvproc.stages.common.correlated_inputs`` with its warnings printed."""
    return C.correlated_inputs(campaign, gap_dir, correlated, warn)


one_campaign, analysis_model = C.one_campaign, C.analysis_model
