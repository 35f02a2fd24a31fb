"""The fuel-economy stage (study §4.4): fuel, distance and mi/gal per drive-cycle test, and the campaign's
statistics with Grubbs' outlier test. Moved out of ``fmtvproc economy`` (issue 20): the command finds the files
and the folder and prints what :func:`run_economy` returns."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from fmtvproc import artifacts
from fmtvproc.config import load_fuel
from fmtvproc.economy import campaign_economy, economy_of_test
from fmtvproc.errors import FmtvprocError
from fmtvproc.paths import campaign_paths
from fmtvproc.stages.common import FileErrors, Warn, ignore, stage_inputs


@dataclass(frozen=True)
class EconomyTests:
    rows: list  # economy_of_test per test
    used: list[Path]
    configs: list[dict]


@dataclass(frozen=True)
class EconomyResult:
    table: object  # pandas.DataFrame, a row per test
    summary: dict  # campaign_economy's statistics
    written: dict  # artifact name -> path


def read_tests(files: list[Path], fuel: str = "df2", warn: Warn = ignore) -> EconomyTests:
    """Each drive-cycle table's fuel, distance and economy with the ``fuel`` config's density (other kinds are
    passed over; one bad file does not stop the others, but none usable is the first one's error)."""
    fuel_cfg = load_fuel(fuel)
    rows, used, configs, skipped = [], [], [], FileErrors(warn)
    for f in files:
        try:
            art = artifacts.read_table(f, schema="decoded")
            if art.config.get("kind", "drive_cycle") != "drive_cycle":
                continue
            rows.append(economy_of_test(art.table, fuel_cfg, test_id=art.config.get("test", f.stem), path=f))
            used.append(f)
            configs.append(art.config)
        except FmtvprocError as exc:
            skipped.add(exc)
    skipped.report(used)
    return EconomyTests(rows=rows, used=used, configs=configs)


def run_economy(files: list[Path], *, folder: Path, campaign: str, fuel: str = "df2", warn: Warn = ignore,
                read: EconomyTests | None = None) -> EconomyResult:
    """The campaign's fuel economy of the drive-cycle tables ``files`` into ``folder`` (the params folder), for the
    campaign named ``campaign`` (the table's key column): ``fuel_economy.parquet`` and its figure. ``read``: what
    :func:`read_tests` gave for ``files``, if the caller read them already."""
    from fmtvproc import plots

    if read is None:
        read = read_tests(files, fuel, warn)
    fuel_cfg = load_fuel(fuel)
    table, stats = campaign_economy(read.rows)
    # the figure before the table: make's target is the table, so a step stopped in between is redone
    figure = plots.fuel_economy_tests(table, stats, folder / "fuel_economy.png")
    target = artifacts.write_table(table, folder / "fuel_economy.parquet",
                                   schema="fuel_economy/1", sources=artifacts.source_entries(read.used),
                                   config={"fuel": fuel_cfg.name, "density_kg_per_l": fuel_cfg.density_kg_per_l},
                                   meta=stats, keys={"campaign": campaign})
    return EconomyResult(table=table, summary=stats, written={"fuel_economy": target, "figure": figure})


def summary(res: EconomyResult) -> dict:
    """What ``fmtvproc --json economy`` prints."""
    return {"tests": res.table.to_dict(orient="records"), **res.summary,
            "artifact": str(res.written["fuel_economy"]), "figure": str(res.written["figure"])}


def run(campaign: str | None = None, inputs: list[str] | None = None, *, out: Path | None = None, fuel: str = "df2",
        warn: Warn = ignore) -> EconomyResult:
    """``fmtvproc economy``: the tables the ``inputs`` patterns name (default: the ``campaign``'s decoded tables)
    into ``out`` (default: their build folder's params/, refused for some of its tables)."""
    given = stage_inputs(inputs, campaign_paths(campaign))
    folder = given.output(out, "params")
    read = read_tests(given.files, fuel, warn)
    return run_economy(given.files, folder=folder, campaign=given.campaign(read.configs, read.used, folder),
                       fuel=fuel, read=read)
