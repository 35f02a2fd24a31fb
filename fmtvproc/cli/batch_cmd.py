"""``fmtvproc batch``: whole campaigns on dask.distributed, or one campaign's steps as make rules."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Annotated

import typer

from fmtvproc import pipeline
from fmtvproc.atomic import atomic_write
from fmtvproc.cli.output import OPTIONS, emit, error, progress
from fmtvproc.decode.manifest import load_manifest
from fmtvproc.errors import EXIT_NO_RESULT, UsageError
from fmtvproc.paths import campaign_paths

STAGES = ("decode", "coastdown", "bsfc", "shifts", "economy", "converter", "simulate", "gap", "variants", "report")


def _plan(ref: str, root: Path) -> pipeline.Plan:
    paths = campaign_paths(ref, root=root)
    if not paths.manifest.is_file():
        raise UsageError("no manifest.toml in the campaign folder", path=paths.raw_dir,
                         hint="give a campaign folder (or a name under sample_logs/) with a manifest.toml")
    return pipeline.plan(load_manifest(paths.manifest), ref, paths, root=root)


def _select(plan: pipeline.Plan, stages: list[str]) -> pipeline.Plan:
    """The steps of these stages and every step they need."""
    keep = {s.name for s in plan.steps if s.stage in stages}
    for step in reversed(plan.steps):
        if step.name in keep:
            keep.update(step.after)
    return pipeline.Plan(campaign=plan.campaign, ref=plan.ref, manifest=plan.manifest, configs=plan.configs,
                         steps=tuple(s for s in plan.steps if s.name in keep))


def batch(
    campaigns: Annotated[list[str] | None, typer.Argument(help="campaign folders or names under sample_logs/ "
                                                          "(default: the current campaign)")] = None,
    scheduler: Annotated[str, typer.Option("--scheduler", help="'local' (a LocalCluster) or a dask scheduler "
                                           "address, e.g. tcp://host:8786")] = "local",
    workers: Annotated[int, typer.Option("--workers", help="worker processes of the LocalCluster")] = 2,
    stage: Annotated[list[str] | None, typer.Option("--stage", help="only this stage and what it needs "
                                                    "(repeatable)")] = None,
    force: Annotated[bool, typer.Option("--force", help="run every step, also those whose outputs are newer "
                                        "than their inputs")] = False,
    makefile: Annotated[Path | None, typer.Option("--makefile", help="write the campaign's steps as make rules "
                                                  "to this file instead of running them (one campaign)")] = None,
):
    """Run the pipeline of one or many campaigns (decode per test, the parameter stages, simulate, gap, variants,
    report) on dask.distributed, each step after the steps whose outputs it reads; the artifacts are those of
    make all, byte for byte. Steps whose outputs are newer than their inputs are not run again."""
    root = Path(os.path.abspath(Path.cwd()))
    refs = list(campaigns or [OPTIONS.campaign or campaign_paths(None).name])
    unknown = sorted(set(stage or []) - set(STAGES))
    if unknown:
        raise UsageError(f"unknown stage '{unknown[0]}'", hint=f"use one of: {', '.join(STAGES)}")
    plans = [_plan(r, root) for r in refs]
    if stage:
        plans = [_select(p, stage) for p in plans]
    if makefile is not None:
        if len(plans) != 1:
            raise UsageError("--makefile writes the rules of one campaign", hint="give one campaign")
        text = pipeline.makefile(plans[0])
        atomic_write(makefile, lambda fh: fh.write(text.encode()), make_parents=True)
        emit({"makefile": str(makefile), "steps": len(plans[0].steps)},
             [f"{makefile}: {len(plans[0].steps)} steps of campaign {plans[0].campaign}"])
        return
    if workers < 1:
        raise UsageError(f"--workers must be at least 1, got {workers}", hint="give 1 or more")
    from fmtvproc import batch as B

    client, cluster = B.client_for(scheduler, workers)
    try:
        n = sum(len(p.steps) for p in plans)
        progress(f"{n} steps of {len(plans)} campaign(s) on {scheduler}")
        outcomes = B.execute(plans, client, root=root, force=force,
                             on_outcome=lambda o: progress(f"{o.campaign} {o.name}: {o.status}"
                                                           + (f" ({o.seconds:.1f} s)" if o.seconds else "")))
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    lines = []
    for o in outcomes:
        tail = f" ({o.seconds:.1f} s)" if o.status == B.DONE else ""
        lines.append(f"{o.campaign} {o.name}: {o.status}{tail}")
        if o.message and o.status == B.FAILED:
            lines += [f"    {ln}" for ln in o.message.splitlines()]
    failed = [o for o in outcomes if o.status == B.FAILED]
    emit({"steps": [o.as_dict() for o in outcomes], "failed": len(failed)}, lines)
    if failed:
        first = failed[0]
        code = max(o.exit_code for o in failed) or EXIT_NO_RESULT
        error(f"{len(failed)} step(s) failed, first {first.campaign} {first.name}: "
              f"{first.message.splitlines()[0] if first.message else 'exit ' + str(first.exit_code)}", code)
        raise typer.Exit(code)
