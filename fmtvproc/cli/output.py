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


def warn(text: str) -> None:
    sys.stderr.write(f"warning: {text}\n")


class FileErrors:
    """The files a stage reading many could not use: one bad file does not stop the others (each is a warning),
    but when none was usable the first one's error is the stage's error, so a single bad file gives one error
    line, not a warning and a vaguer error."""

    def __init__(self) -> None:
        self.errors: list = []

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
                warn(exc.message())
        if first is not None:
            raise first


def progress(text: str) -> None:
    """A long step's progress line: on a terminal only, never in batch or with --json (DESIGN.md §5)."""
    if not OPTIONS.json and sys.stderr.isatty():
        sys.stderr.write(f"  {text}\n")
