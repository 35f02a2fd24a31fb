"""Run campaigns' pipeline steps on dask.distributed (``fmtvproc batch``): the steps of :mod:`fmtvproc.pipeline`,
each a task that runs after the tasks whose outputs it reads, on a LocalCluster or a running scheduler.

A step calls, in-process, the stage (``fmtvproc.stages.<stage>.run``) that the ``fmtvproc`` command of ``make
all`` calls, with the step's options, in the same working folder, so the artifacts are the same bytes; nothing is
printed or redirected (the step's warnings are kept with its outcome). Like make, a step whose outputs are all
newer than its inputs is not run again (``force`` runs it anyway). Workers of a remote scheduler must have
fmtvproc installed and see the campaign and build folders at the same paths as the submitting machine (a shared
file system).

dask is an optional dependency (``pip install 'fmtvproc[dask]'``); nothing here imports it before it is needed.
"""

from __future__ import annotations

import importlib
import inspect
import os
import time
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from fmtvproc.errors import EXIT_NO_RESULT, FmtvprocError, UsageError
from fmtvproc.pipeline import Plan, Step

#: environment variables a worker takes over from the submitting process (where configs and campaigns are)
FORWARDED_ENV = ("FMTVPROC_CONFIGS", "FMTVPROC_CAMPAIGN")
DONE, CURRENT, FAILED, SKIPPED = "done", "up to date", "failed", "not run"


@dataclass(frozen=True)
class StepOutcome:
    """What became of one step: done, up to date, failed (with the command's error lines), or not run because a
    step it needs failed."""

    campaign: str
    name: str
    status: str
    exit_code: int
    message: str
    seconds: float
    warnings: tuple[str, ...] = ()

    def as_dict(self) -> dict:
        return {"campaign": self.campaign, "step": self.name, "status": self.status, "exit_code": self.exit_code,
                "message": self.message, "seconds": round(self.seconds, 3), "warnings": list(self.warnings)}


def up_to_date(step: Step, root: Path) -> bool:
    """make's rule: every output exists and none is older than any input."""
    try:
        oldest_out = min((root / o).stat().st_mtime_ns for o in step.outputs)
    except FileNotFoundError:
        return False
    newest_in = max(((root / i).stat().st_mtime_ns for i in step.inputs if (root / i).exists()), default=0)
    return oldest_out >= newest_in


def run_step(root: str, env: dict, campaign: str, ref: str, step: Step, force: bool,
             *upstream: StepOutcome) -> StepOutcome:
    """Run one step in this process (a dask task): its stage's ``run`` (``fmtvproc.stages.<stage>``) for the
    campaign ``ref`` with the step's options, as its command would; its warnings are kept with the outcome."""
    failed = [u for u in upstream if u.status in (FAILED, SKIPPED)]
    if failed:
        return StepOutcome(campaign, step.name, SKIPPED, 0, f"{failed[0].name} did not finish", 0.0)
    os.chdir(root)
    os.environ.update(env)
    if not force and up_to_date(step, Path(root)):
        return StepOutcome(campaign, step.name, CURRENT, 0, "", 0.0)
    stage = importlib.import_module(f"fmtvproc.stages.{step.stage}")
    warnings: list[str] = []
    extra = {"warn": warnings.append} if "warn" in inspect.signature(stage.run).parameters else {}
    start = time.perf_counter()
    try:
        stage.run(ref, **{k: list(v) if isinstance(v, tuple) else v for k, v in step.options}, **extra)
    except FmtvprocError as exc:  # bad input, or no result: the command's error line
        return StepOutcome(campaign, step.name, FAILED, exc.exit_code, f"error: {exc.message()}",
                           time.perf_counter() - start, tuple(warnings))
    except Exception as exc:  # a bug, not bad input: say which step and keep the traceback for the report
        return StepOutcome(campaign, step.name, FAILED, EXIT_NO_RESULT,
                           f"internal error {type(exc).__name__}: {exc}\n{traceback.format_exc()}",
                           time.perf_counter() - start, tuple(warnings))
    return StepOutcome(campaign, step.name, DONE, 0, "", time.perf_counter() - start, tuple(warnings))


def client_for(scheduler: str, workers: int):
    """A dask client: a LocalCluster of ``workers`` single-threaded processes for ``"local"``, else a connection
    to the scheduler at that address. Returns (client, cluster or None)."""
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError as exc:
        raise UsageError("fmtvproc batch needs dask.distributed, which is not installed",
                         hint="pip install 'fmtvproc[dask]'") from exc
    import logging

    if scheduler == "local":
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None,
                               silence_logs=logging.ERROR)
        return Client(cluster), cluster
    try:
        return Client(scheduler, timeout="20s"), None
    except (OSError, TimeoutError, ValueError) as exc:
        raise UsageError(f"cannot reach the dask scheduler at {scheduler} ({exc})",
                         hint="give its address as tcp://host:8786, or --scheduler local") from exc


def execute(plans: Sequence[Plan], client, *, root: Path, force: bool = False,
            on_outcome: Callable[[StepOutcome], None] | None = None) -> list[StepOutcome]:
    """Submit every step of every plan, each after the steps it needs, and collect the outcomes in plan order."""
    from dask.distributed import as_completed

    names = [p.campaign for p in plans]
    if len(set(names)) < len(names):
        twice = sorted({n for n in names if names.count(n) > 1})
        raise UsageError(f"two campaigns would write build/{twice[0]}", hint="give campaigns of different names")
    env = {k: os.environ[k] for k in FORWARDED_ENV if k in os.environ}
    futures = {}
    for p in plans:
        for step in p.steps:
            upstream = [futures[(p.campaign, a)] for a in step.after]
            futures[(p.campaign, step.name)] = client.submit(
                run_step, str(root), env, p.campaign, p.ref, step, force, *upstream, key=f"{p.campaign}/{step.name}",
                pure=False)
    for fut in as_completed(list(futures.values())):
        if on_outcome is not None:
            on_outcome(fut.result())
    return [f.result() for f in futures.values()]
