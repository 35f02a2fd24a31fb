"""Atomic file writes (docs/contract.md §1): a temporary file beside the target, flushed to disk, then renamed over it,
so a failed step never leaves a half-written file and the previous one stays intact."""

from __future__ import annotations

import gzip
import os
import tempfile
from collections.abc import Callable
from pathlib import Path

from fmtvproc.errors import ArtifactError

#: permissions of a written file: read-write for its owner, readable by everyone (what open() gives under the
#: usual umask 022), not mkstemp's private 0600
FILE_MODE = 0o644


def atomic_write(path: str | Path, write: Callable, *, gzip_level: int | None = None,
                 make_parents: bool = False) -> Path:
    """Write through ``write(binary_file)`` and rename into place (``make_parents``: create a missing folder).

    ``gzip_level`` compresses the stream deterministically (no file name, modification time 0). An OSError
    becomes an ArtifactError naming the file; anything else (an interrupt) propagates after the clean-up."""
    path = Path(path)
    try:
        if make_parents:
            path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    except OSError as exc:
        raise ArtifactError(f"cannot create the file: {exc.strerror or exc}", path=path,
                            hint="check the output folder is a writable directory") from exc
    try:
        with os.fdopen(fd, "w+b") as raw:
            if gzip_level is not None:
                with gzip.GzipFile(filename="", mode="wb", fileobj=raw, mtime=0, compresslevel=gzip_level) as gz:
                    write(gz)
            else:
                write(raw)
            raw.flush()
            os.fsync(raw.fileno())
        os.chmod(tmp_name, FILE_MODE)  # mkstemp's file is private (0600); an artifact is for everyone to read
        os.replace(tmp_name, path)
    except BaseException as exc:
        Path(tmp_name).unlink(missing_ok=True)
        if isinstance(exc, OSError):
            raise ArtifactError(f"cannot write the file: {exc.strerror or exc}", path=path,
                                hint="check the folder is writable and the disk is not full") from exc
        raise
    return path
