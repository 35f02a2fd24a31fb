"""The simulation stage (study §5): a model config over a drive cycle, the 10 Hz trace with its fuel, distance,
economy, trace following and energy balance. Moved out of ``fmtvproc simulate`` (issue 20): the command parses
its options and prints what :func:`run` returns."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from fmtvproc.config import load_cycle
from fmtvproc.config.registry import available, resolve
from fmtvproc.errors import UsageError
from fmtvproc.paths import campaign_paths

METHODS = ("dynamic", "kinematic")
#: the cycle the study's models are simulated over in a campaign's pipeline (study §6.4, §7.2)
SIMULATE_CYCLE = "ftp72"
# the pipeline's graph reads SIMULATE_CYCLE, and `fmtvproc batch --help` the graph: the tables' libraries are
# imported by run, not here


@dataclass(frozen=True)
class SimulateRun:
    summary: dict  # fuel, distance, economy, trace following, energy balance in MJ, model, cycle, method, trace
    balance_j: dict  # the energy balance, J
    trace: Path  # the trace written
    aside: bool  # not a step of make all: written beside the campaign's folder


def pipeline_trace(model_path: Path, cycle: str, cycle_path: Path, method: str) -> str | None:
    """The file name make all gives this run's trace (``fmtvproc.pipeline``: every model config over its cycle,
    dynamic, named by the config's file), or None when make all does not run it."""
    if method != "dynamic" or cycle != SIMULATE_CYCLE or resolve("cycles", cycle).resolve() != cycle_path.resolve():
        return None
    stem = model_path.stem
    if stem not in available("models") or resolve("models", stem).resolve() != model_path.resolve():
        return None
    return f"{stem}_{SIMULATE_CYCLE}.parquet"


def run(campaign: str | None = None, *, model: str = "fmtv_allison_baseline", cycle: str = "ftp72",
        method: str = "dynamic", out: Path | None = None) -> SimulateRun:
    """Simulate the ``model`` config over the ``cycle`` and write the trace to ``out``; by default where make all
    writes it (``build/<campaign>/sim/``) for a run make all makes (a model config over FTP-72, dynamic), else
    beside the campaign's folder (``build/files/sim/``), never in it."""
    from fmtvproc import artifacts
    from fmtvproc.sim.model import load_sim_model
    from fmtvproc.sim.simulate import simulate_cycle
    from fmtvproc.sim.summary import summarize

    if method not in METHODS:
        raise UsageError(f"unknown method '{method}'", hint="use --method dynamic or --method kinematic")
    sim_model = load_sim_model(model)
    drive_cycle = load_cycle(cycle)
    params = sim_model.params()
    result = simulate_cycle(params, drive_cycle, driver=sim_model.driver, dt_s=sim_model.time_step_s,
                            method=method)
    table = result.table
    summary = summarize(table, sim_model.fuel)
    balance = result.energy_balance()
    summary["energy_balance_mj"] = {k: round(v / 1e6, 6) for k, v in balance.items()}
    suffix = "" if method == "dynamic" else "_kinematic"
    aside = False
    if out is None:
        made = pipeline_trace(sim_model.path, drive_cycle.name, drive_cycle.path, method)
        if made is not None:  # the file make all writes, under the name it expects
            out = campaign_paths(campaign).stage_dir("sim") / made
        else:  # a run the campaign's pipeline does not make stays out of its folder (and its report)
            out = Path("build") / "files" / "sim" / f"{sim_model.name}_{drive_cycle.name}{suffix}.parquet"
            aside = True
    sources = artifacts.source_entries([sim_model.path, drive_cycle.path])
    artifacts.write_table(table, out, schema="sim_trace/1", sources=sources,
                          config={"model": sim_model.name, "cycle": drive_cycle.name, "method": method,
                                  "time_step_s": sim_model.time_step_s, "effects": list(params.effects)},
                          meta={"summary": summary})
    summary.update({"model": sim_model.name, "cycle": drive_cycle.name, "method": method, "trace": str(out)})
    return SimulateRun(summary=summary, balance_j=balance, trace=out, aside=aside)
