"""One exception hierarchy for the package (docs/contract.md §5).

Every error the user can cause or fix derives from :class:`FmtvprocError`; the CLI catches it once at the top
and prints ``error: <file>[:<line>]: <what is wrong> (<what to do>)`` with exit status 2 (bad input or usage)
or 1 (the data do not support a result). Anything else is a bug and keeps its traceback.
"""

from __future__ import annotations

from pathlib import Path

EXIT_OK = 0
EXIT_NO_RESULT = 1
EXIT_BAD_INPUT = 2


class FmtvprocError(Exception):
    """Base of every error that the CLI reports as one line.

    Parameters
    ----------
    what : what is wrong, in words a test engineer understands.
    path : the file concerned (optional).
    line : 1-based line (or row) in that file (optional).
    hint : what to do about it (optional).
    """

    exit_code = EXIT_BAD_INPUT

    def __init__(self, what: str, *, path: str | Path | None = None, line: int | None = None, hint: str | None = None):
        self.what = what
        self.path = None if path is None else str(path)
        self.line = line
        self.hint = hint
        super().__init__(self.message())

    def message(self) -> str:
        where = ""
        if self.path is not None:
            where = f"{self.path}:{self.line}: " if self.line is not None else f"{self.path}: "
        hint = f" ({self.hint})" if self.hint else ""
        text = f"{where}{self.what}{hint}"
        # one line whatever a library's text quoted in ``what`` holds (a parser's message may end in a newline)
        return " ".join(text.split()) if "\n" in text or "\r" in text else text


class UsageError(FmtvprocError):
    """Bad command-line usage: missing arguments, unknown names."""


class ConfigError(FmtvprocError):
    """A config file is missing, unreadable, or has a wrong or missing key."""

    def __init__(self, what: str, *, path: str | Path | None = None, key: str | None = None, line: int | None = None,
                 hint: str | None = None):
        self.key = key
        if key is not None:
            what = f"key '{key}': {what}"
        super().__init__(what, path=path, line=line, hint=hint or "fix the value in the config file")


class InputDataError(FmtvprocError):
    """A raw or intermediate input file is malformed (bad header, bad value, wrong schema)."""


class ArtifactError(FmtvprocError):
    """An artifact cannot be written or does not follow its schema."""


class NoResultError(FmtvprocError):
    """The inputs are valid but do not support a result (e.g. no valid coast-down run): exit status 1."""

    exit_code = EXIT_NO_RESULT
