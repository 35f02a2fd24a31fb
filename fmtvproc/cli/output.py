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


def progress(text: str) -> None:
    """A long step's progress line: on a terminal only, never in batch or with --json (DESIGN.md §5)."""
    if not OPTIONS.json and sys.stderr.isatty():
        sys.stderr.write(f"  {text}\n")
