"""Where configs live and how a name becomes a file.

Configs sit under ``configs/<kind>/<name>.toml`` of the project (or the folder ``FMTVPROC_CONFIGS`` names). A
reference may be a bare name (``cat_c7``) or a path to a file (``my_engine.toml``).
"""

from __future__ import annotations

import os
from pathlib import Path

from fmtvproc.errors import ConfigError

KINDS = ("vehicles", "engines", "transmissions", "shift_schedules", "tracks", "fuels", "fuel_maps", "coastdown",
         "models", "variants", "report", "channels", "cycles")


def configs_root() -> Path:
    """The configs folder: ``$FMTVPROC_CONFIGS`` or ``configs/`` beside the package. A ``FMTVPROC_CONFIGS`` that
    names no folder is an error (never the shipped configs in its place, never "no configs" silently)."""
    env = os.environ.get("FMTVPROC_CONFIGS")
    if not env:
        return Path(__file__).resolve().parents[2] / "configs"
    root = Path(env)
    if not root.is_dir():
        raise ConfigError("FMTVPROC_CONFIGS names no folder", path=root,
                          hint="point it at a folder holding <kind>/<name>.toml (as configs/ does), or unset it")
    return root


def available(kind: str) -> list[str]:
    """Names of the configs of one kind."""
    suffix = ".csv" if kind == "cycles" else ".toml"
    folder = configs_root() / kind
    return sorted(p.stem for p in folder.glob(f"*{suffix}")) if folder.is_dir() else []


def resolve(kind: str, ref: str | Path, *, referenced_from: Path | None = None) -> Path:
    """The file of a config reference: a path to an existing file, or a name under ``configs/<kind>/``.

    A relative path is taken from the working folder, or else from the folder of the config that names it
    (``referenced_from``), so that configs written side by side (fmtvproc gap's) can name each other."""
    suffix = ".csv" if kind == "cycles" else ".toml"
    candidate = Path(ref)
    if candidate.suffix.lower() == suffix or candidate.parent != Path("."):
        if candidate.is_file():
            return candidate
        beside = referenced_from.parent / candidate if referenced_from is not None else None
        if beside is not None and not candidate.is_absolute() and beside.is_file():
            return beside
        raise ConfigError(f"{kind[:-1].replace('_', ' ')} file not found", path=candidate,
                          hint="check the path")
    path = configs_root() / kind / f"{ref}{suffix}"
    if path.is_file():
        return path
    names = ", ".join(available(kind)) or "none"
    where = referenced_from if referenced_from is not None else configs_root() / kind
    raise ConfigError(f"no {kind[:-1].replace('_', ' ')} config named '{ref}'", path=where,
                      hint=f"use one of: {names}, or give a path to a {suffix} file")
