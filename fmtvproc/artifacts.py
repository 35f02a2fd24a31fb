"""Artifact I/O (docs/contract.md §1): Parquet tables with units, provenance and schema metadata.

Writes are atomic (a temporary file in the target folder, flushed, then renamed over the target) and
deterministic (the same table and metadata give byte-identical files). Reads check the schema name and the
required columns and say what is missing. CSV with the same header is accepted wherever a table is read.
"""

from __future__ import annotations

import hashlib
import itertools
import json
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from fmtvproc import __version__
from fmtvproc.atomic import atomic_write
from fmtvproc.errors import ArtifactError, InputDataError
from fmtvproc.units import unit_of

META_SCHEMA = "fmtvproc.schema"
META_VERSION = "fmtvproc.version"
META_UNITS = "fmtvproc.units"
META_SOURCES = "fmtvproc.sources"
META_CONFIG = "fmtvproc.config"
META_EXTRA = "fmtvproc.meta"
#: rows per Parquet row group (and per conversion from pandas when writing)
ROW_GROUP_ROWS = 262_144


@dataclass(frozen=True)
class Artifact:
    """A table read back from an artifact, with its metadata."""

    table: pd.DataFrame
    schema: str
    units: Mapping[str, str]
    sources: list
    config: Mapping
    meta: Mapping
    path: Path


def sha256_of(path: str | Path) -> str:
    """SHA-256 hex digest of a file, read in 1 MiB blocks."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def source_entries(paths: Iterable[str | Path]) -> list[dict]:
    """The ``fmtvproc.sources`` entries of input files: file name and SHA-256, sorted by name.

    Only the file name is recorded, not the folder, so a campaign processed in another folder gives the same
    bytes."""
    entries = [{"file": Path(p).name, "sha256": sha256_of(p)} for p in paths]
    return sorted(entries, key=lambda e: (e["file"], e["sha256"]))


def _json(obj) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), ensure_ascii=False, default=str)


def units_for(columns: Iterable[str], overrides: Mapping[str, str] | None = None) -> dict[str, str]:
    """Units of the columns from their names (docs/contract.md §6), with explicit overrides.

    Raises ArtifactError for a column that looks physical but has no unit suffix and no override."""
    overrides = dict(overrides or {})
    units = {}
    for col in columns:
        unit = overrides.get(col, unit_of(col))
        if unit is None:
            raise ArtifactError(f"column '{col}' looks physical but has no unit suffix (docs/contract.md §6)",
                                hint="rename it with its unit suffix, e.g. _kph, _nm, _s")
        units[col] = unit
    return units


def write_table_parts(parts: Iterable[pd.DataFrame | pa.Table], path: str | Path, *, schema: str,
                      sources: Iterable[Mapping] = (), units: Mapping[str, str] | None = None,
                      config: Mapping | None = None, meta: Mapping | None = None) -> Path:
    """Write a table given as consecutive parts (the same columns and types, each a row group) as one Parquet
    artifact, atomically and deterministically, holding one part in memory at a time; as :func:`write_table`
    otherwise (no ``keys``). ``parts`` must yield at least one part: DataFrames, or Arrow tables of one schema
    (written as they are, without a round trip through pandas)."""
    path = Path(path)
    if "/" not in schema:
        raise ArtifactError(f"schema '{schema}' is not '<name>/<version>'", path=path)
    parts = iter(parts)
    first = next(parts, None)
    if first is None:
        raise ArtifactError("no rows to write", path=path)
    arrow = isinstance(first, pa.Table)
    columns = first.column_names if arrow else first.columns
    own = first.schema if arrow else pa.Schema.from_pandas(first.iloc[:0], preserve_index=False)
    schema_arrow = own.with_metadata(
        {k.encode(): v.encode() for k, v in _metadata(schema, columns, units, sources, config, meta).items()})

    def write(fh):
        with pq.ParquetWriter(fh, schema_arrow, compression="zstd", write_statistics=True) as writer:
            for part in itertools.chain([first], parts):
                writer.write_table(part if arrow else pa.Table.from_pandas(part, schema=schema_arrow,
                                                                            preserve_index=False))

    return atomic_write(path, write, make_parents=True)


def _metadata(schema: str, columns, units, sources, config, meta) -> dict[str, str]:
    return {
        META_SCHEMA: schema,
        META_VERSION: __version__,
        META_UNITS: _json(units_for(columns, units)),
        META_SOURCES: _json(list(sources)),
        META_CONFIG: _json(dict(config or {})),
        META_EXTRA: _json(dict(meta or {})),
    }


def write_table(table: pd.DataFrame, path: str | Path, *, schema: str, sources: Iterable[Mapping] = (),
                units: Mapping[str, str] | None = None, config: Mapping | None = None,
                meta: Mapping | None = None, keys: Mapping[str, str] | None = None) -> Path:
    """Write ``table`` to ``path`` as a Parquet artifact, atomically and deterministically.

    Parameters
    ----------
    table : the data; its index is dropped (keep what matters in columns).
    path : target file; its folder is created when missing.
    schema : ``"<name>/<version>"``, e.g. ``"decoded/1"``.
    sources : entries from :func:`source_entries` (input file names with SHA-256).
    units : unit overrides; all other units follow from the column names.
    config : the config used (JSON-serialisable mapping), stored as ``fmtvproc.config``.
    meta : further key-value metadata of the stage (JSON-serialisable), stored as ``fmtvproc.meta``.
    keys : constant string columns added where the table lacks them, e.g. ``{"campaign": ..., "test": ...}``,
        so that artifacts of many campaigns can be queried together through one path glob (README).
    """
    path = Path(path)
    missing_keys = {k: v for k, v in (keys or {}).items() if k not in table.columns}
    if missing_keys:
        table = table.assign(**{k: pd.Series([str(v)] * len(table), index=table.index, dtype="str")
                                for k, v in missing_keys.items()})
    if "/" not in schema:
        raise ArtifactError(f"schema '{schema}' is not '<name>/<version>'", path=path)
    schema_arrow = pa.Schema.from_pandas(table.iloc[:0], preserve_index=False)
    metadata = _metadata(schema, table.columns, units, sources, config, meta)
    # keep pandas' own metadata out: it records the pandas version and index details that would make the
    # bytes depend on the environment rather than on the data
    schema_arrow = schema_arrow.with_metadata({k.encode(): v.encode() for k, v in metadata.items()})
    def write(fh):
        # row groups converted one at a time: a long table never exists twice in memory (pandas and Arrow)
        with pq.ParquetWriter(fh, schema_arrow, compression="zstd", write_statistics=True) as writer:
            for start in range(0, max(len(table), 1), ROW_GROUP_ROWS):
                part = pa.Table.from_pandas(table.iloc[start:start + ROW_GROUP_ROWS], schema=schema_arrow,
                                            preserve_index=False)
                writer.write_table(part)

    return atomic_write(path, write, make_parents=True)


def read_table(path: str | Path, *, schema: str | None = None, required: Iterable[str] = ()) -> Artifact:
    """Read an artifact (Parquet) or a CSV with the same header, checking schema and required columns.

    Parameters
    ----------
    schema : expected schema name (without version), e.g. ``"decoded"``; None accepts any.
    required : columns that must be present.
    """
    path = Path(path)
    if not path.exists():
        raise InputDataError("file not found", path=path, hint="check the path, or run the stage that writes it")
    if path.suffix.lower() == ".csv":
        return _read_csv(path, required)
    try:
        pf = pq.ParquetFile(path)
        arrow = pf.read()
    except (pa.ArrowException, OSError) as exc:
        raise InputDataError(f"not a readable Parquet file ({exc})", path=path,
                             hint="rerun the stage that writes it") from exc
    raw = {k.decode(): v.decode() for k, v in (arrow.schema.metadata or {}).items()}
    found_schema = raw.get(META_SCHEMA)
    if found_schema is None:
        raise InputDataError("not an fmtvproc artifact (no fmtvproc.schema metadata)", path=path,
                             hint="write it with fmtvproc, or give a CSV with the canonical header")
    if schema is not None and found_schema.split("/")[0] != schema:
        raise InputDataError(f"schema is '{found_schema}', expected '{schema}'", path=path,
                             hint="give the artifact this stage reads")
    table = arrow.to_pandas()
    _check_required(table, required, path)
    if found_schema.startswith("decoded"):
        _check_samples(table, path, first_line=None)
    try:
        return Artifact(table=table, schema=found_schema, units=json.loads(raw.get(META_UNITS, "{}")),
                        sources=json.loads(raw.get(META_SOURCES, "[]")),
                        config=json.loads(raw.get(META_CONFIG, "{}")), meta=json.loads(raw.get(META_EXTRA, "{}")),
                        path=path)
    except json.JSONDecodeError as exc:
        raise InputDataError(f"corrupt fmtvproc metadata ({exc})", path=path,
                             hint="rerun the stage that writes it") from exc


def _read_csv(path: Path, required: Iterable[str]) -> Artifact:
    try:
        table = pd.read_csv(path, comment="#")
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        raise InputDataError(f"not a readable CSV table ({exc})", path=path,
                             hint="give a CSV with one header line of canonical column names") from exc
    _check_required(table, required, path)
    try:
        units = units_for(table.columns)
    except ArtifactError as exc:
        raise InputDataError(exc.what, path=path, hint=exc.hint) from exc
    _check_last_line(path, len(table.columns))
    _check_samples(table, path, first_line=2)
    return Artifact(table=table, schema="csv", units=units, sources=[{"file": path.name, "sha256": sha256_of(path)}],
                    config={}, meta={}, path=path)


def _check_last_line(path: Path, n_columns: int) -> None:
    """A CSV whose last line has fewer fields than its header was cut mid-row (pandas would fill the rest with
    missing values): an InputDataError naming the line."""
    lines = path.read_bytes().decode("utf-8", errors="replace").splitlines()
    last = len(lines)
    while last > 0 and (not lines[last - 1].strip() or lines[last - 1].lstrip().startswith("#")):
        last -= 1
    if last > 1 and lines[last - 1].count(",") + 1 < n_columns:
        raise InputDataError(f"the last line holds {lines[last - 1].count(',') + 1} of the header's {n_columns} "
                             "fields: the file is cut mid-row", path=path, line=last,
                             hint="give the whole file, or remove the cut line")


def _check_samples(table: pd.DataFrame, path: Path, *, first_line: int | None) -> None:
    """A table of samples (decoded, a run, a CSV with the canonical header): at least two rows, numbers in every
    column with a unit, and a finite time_s that only increases; else an InputDataError naming the first bad row
    (``first_line``: the file line of the first row, for a CSV)."""

    def where(i: int) -> str:
        return f"line {i + first_line}" if first_line is not None else f"row {i}"

    if "time_s" in table and len(table) < 2:
        raise InputDataError(f"{len(table)} row(s): a table of samples needs at least two", path=path,
                             hint="give the whole recording")
    for col in table.columns:
        if not unit_of(col) or pd.api.types.is_numeric_dtype(table[col]) or pd.api.types.is_bool_dtype(table[col]):
            continue
        values = pd.to_numeric(table[col], errors="coerce")
        bad = np.flatnonzero(values.isna().to_numpy() & table[col].notna().to_numpy())
        if bad.size:
            raise InputDataError(f"column {col} holds {table[col].iloc[bad[0]]!r} at {where(int(bad[0]))}, not a "
                                 "number", path=path, hint="give numbers (empty for a missing value)")
        table[col] = values
    if "time_s" in table:
        t = table["time_s"].to_numpy(dtype=float)
        bad = np.flatnonzero(~np.isfinite(t))
        if bad.size:
            raise InputDataError(f"time_s is missing at {where(int(bad[0]))}", path=path,
                                 hint="every sample needs its time")
        back = np.flatnonzero(np.diff(t) <= 0)
        if back.size:
            i = int(back[0]) + 1
            raise InputDataError(f"time_s goes from {t[i - 1]:.6g} to {t[i]:.6g} s at {where(i)}: it must only "
                                 "increase", path=path, hint="sort the samples by time and drop repeated ones")


def _check_required(table: pd.DataFrame, required: Iterable[str], path: Path) -> None:
    missing = [c for c in required if c not in table.columns]
    if missing:
        raise InputDataError(f"missing column(s) {', '.join(missing)}", path=path,
                             hint="give a table with these columns, or rerun the stage that writes it")
