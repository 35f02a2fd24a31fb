"""What every command shares: the global options, JSON summaries, and messages to stderr."""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass


@dataclass
class Options:
    """Global options, set by the top-level callback."""

    debug: bool = False
    json: bool = False
    campaign: str | None = None


OPTIONS = Options()


def emit(summary: dict, lines: list[str]) -> None:
    """Print a step's result: ``--json`` gives the summary as one JSON object, otherwise the text lines."""
    if OPTIONS.json:
        sys.stdout.write(json.dumps(summary, sort_keys=True, default=str) + "\n")
    else:
        for line in lines:
            sys.stdout.write(line + "\n")


def error(message: str, exit_code: int, *, as_json: bool | None = None) -> None:
    """Report an error on stderr: ``error: <message>``, or under --json (``as_json``, by default
    ``OPTIONS.json``) one JSON object ``{"error": <message>, "exit_code": <status>}``, stdout keeping only results."""
    if OPTIONS.json if as_json is None else as_json:
        sys.stderr.write(json.dumps({"error": message, "exit_code": exit_code}) + "\n")
    else:
        sys.stderr.write(f"error: {message}\n")


def warn(text: str) -> None:
    """A warning on stderr: ``warning: <text>``, or under --json one JSON object ``{"warning": <text>}`` per
    line, so that a script reading stderr parses every line of it."""
    if OPTIONS.json:
        sys.stderr.write(json.dumps({"warning": text}) + "\n")
    else:
        sys.stderr.write(f"warning: {text}\n")


class Bars:
    """Progress on a terminal: a line for text, a bar with counts, elapsed time and the time left for each
    label of :class:`fmtvproc.progress.Step` (rich), gone when its count is complete. ``console`` (a
    ``rich.console.Console``) is for tests; by default stderr."""

    def __init__(self, console=None) -> None:
        self._console = console
        self._live = None
        self._tasks: dict[str, int] = {}

    def _bars(self):
        if self._live is None:
            from rich.console import Console
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeElapsedColumn,
                TimeRemainingColumn,
            )

            self._live = Progress(TextColumn("  {task.description}"), BarColumn(), MofNCompleteColumn(),
                                  TimeElapsedColumn(), TextColumn("left"), TimeRemainingColumn(),
                                  console=self._console or Console(stderr=True), transient=True)
            self._live.start()
        return self._live

    def __call__(self, item) -> None:
        if isinstance(item, str):
            if self._live is not None:
                self._live.console.print(f"  {item}", markup=False, highlight=False)
            else:
                (self._console.file if self._console is not None else sys.stderr).write(f"  {item}\n")
            return
        bars = self._bars()
        task = self._tasks.get(item.label)
        if task is None:
            task = self._tasks[item.label] = bars.add_task(item.label, total=max(item.total, 1))
        bars.update(task, completed=item.done, total=max(item.total, 1), refresh=True)
        if item.done >= item.total:
            bars.remove_task(task)
            del self._tasks[item.label]
            if not self._tasks:
                self.close()

    def close(self) -> None:
        if self._live is not None:
            self._live.stop()
            self._live = None
            self._tasks.clear()


_BARS = Bars()


def progress(item) -> None:
    """A long step's progress, a line or a counted step (``fmtvproc.progress``): on a terminal only, never in
    batch or with --json (docs/contract.md §5)."""
    if not OPTIONS.json and sys.stderr.isatty():
        _BARS(item)


def close_progress() -> None:
    """Take a bar that is still drawn off the terminal (a step that stopped early, an error)."""
    _BARS.close()
