"""How a long computation tells the edge how far it has come, without printing: it calls ``progress(item)``
with a line of text, or with a :class:`Step` (``done`` of ``total`` under a ``label``) that the CLI draws as a
bar with counts and the time left (``fmtvproc.cli.output.progress``). Pure; the bottom layer."""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import TypeVar

T = TypeVar("T")


@dataclass(frozen=True)
class Step:
    label: str
    done: int
    total: int


Progress = Callable[[str | Step], None]


def counted(items: Iterable[T], total: int, label: str, progress: Progress | None) -> Iterator[T]:
    """``items`` as they come, telling ``progress`` one more of ``total`` after each (a no-op without it)."""
    if progress is None:
        yield from items
        return
    progress(Step(label, 0, total))
    for i, item in enumerate(items, 1):
        yield item
        progress(Step(label, i, total))
