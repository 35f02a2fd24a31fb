"""The report stage (docs/report.md): one self-contained HTML page and a Markdown summary of a campaign's build,
beside the study's published figures. Moved out of ``fmtvproc report`` (issue 20).

The edge of :mod:`fmtvproc.report`: this module finds and reads the build's artifacts, figures, the campaign's
raw files and the configs, hashes them, and writes the two files atomically; all content is made by
``fmtvproc.report``."""

from __future__ import annotations

import importlib.metadata
import json
import os
import platform
import tomllib
from dataclasses import dataclass
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from fmtvproc import __version__, artifacts
from fmtvproc import report as R
from fmtvproc import report_render as RR
from fmtvproc.atomic import atomic_write
from fmtvproc.config.registry import configs_root, resolve
from fmtvproc.config.report import load_study_tables
from fmtvproc.decode.manifest import check_test_id, inside_folder
from fmtvproc.errors import ConfigError, InputDataError, UsageError
from fmtvproc.j1939 import resolve_dbc
from fmtvproc.paths import campaign_paths

#: top-level keys of a config that name another config, and its kind (followed for the provenance list)
_CONFIG_REFS = {"vehicle": "vehicles", "engine": "engines", "transmission": "transmissions",
                "shift_schedule": "shift_schedules", "fuel_map": "fuel_maps", "fuel": "fuels", "track": "tracks"}
_PIPELINE_HINT = ("run the pipeline first: make all, or fmtvproc decode, then coastdown, bsfc, shifts, economy, "
                  "simulate, gap, variants")


def _files(build: Path, suffix: str, skip: Path) -> list[tuple[str, Path]]:
    """(relative posix path, file) of every non-hidden file with the suffix under ``build``, sorted; ``skip`` out."""
    found = []
    for p in build.rglob(f"*{suffix}"):
        rel = p.relative_to(build)
        if any(part.startswith(".") for part in rel.parts) or not p.is_file():
            continue
        try:
            p.resolve().relative_to(skip.resolve())
            continue
        except ValueError:
            pass
        found.append((rel.as_posix(), p))
    return sorted(found)


def _artifact_info(rel: str, path: Path) -> R.ArtifactInfo:
    """An artifact's metadata without its data; a file that is not a readable fmtvproc artifact is an error."""
    try:
        with open(path, "rb") as fh:
            pf = pq.ParquetFile(fh)
            raw = {k.decode(): v.decode() for k, v in (pf.schema_arrow.metadata or {}).items()}
            rows = pf.metadata.num_rows
        sha = artifacts.sha256_of(path)
    except (pa.ArrowException, OSError, UnicodeDecodeError) as exc:
        raise InputDataError(f"not a readable Parquet file ({exc})", path=path,
                             hint="rerun the stage that writes it, or remove the file") from exc
    schema = raw.get(artifacts.META_SCHEMA)
    if schema is None:
        raise InputDataError("not an fmtvproc artifact (no fmtvproc.schema metadata)", path=path,
                             hint="remove it from the build folder, or rewrite it with fmtvproc")
    try:
        sources = json.loads(raw.get(artifacts.META_SOURCES, "[]"))
        config = json.loads(raw.get(artifacts.META_CONFIG, "{}"))
        meta = json.loads(raw.get(artifacts.META_EXTRA, "{}"))
    except json.JSONDecodeError as exc:
        raise InputDataError(f"corrupt fmtvproc metadata ({exc})", path=path, hint="rerun the stage that writes it") \
            from exc
    if not (isinstance(sources, list) and all(isinstance(s, dict) and "file" in s and "sha256" in s for s in sources)
            and isinstance(config, dict) and isinstance(meta, dict)):
        raise InputDataError("corrupt fmtvproc metadata (sources, config or meta of the wrong shape)", path=path,
                             hint="rerun the stage that writes it")
    return R.ArtifactInfo(path=rel, schema=schema, version=raw.get(artifacts.META_VERSION, ""), rows=int(rows),
                          sha256=sha, sources=tuple(sources), config=config, meta=meta)


def _read_png(path: Path) -> bytes:
    try:
        return path.read_bytes()
    except OSError as exc:
        raise InputDataError(f"cannot read the figure ({exc.strerror or exc})", path=path,
                             hint="rerun the stage that draws it") from exc


def _manifest(path: Path | None) -> tuple[tuple[dict, ...], tuple[R.FileHash, ...], str | None]:
    """The manifest's tests and the hashes of the manifest and of every file it names (missing ones marked)."""
    if path is None or not path.is_file():
        where = f" ({path.name} not found)" if path is not None else ""
        return (), (), f"The campaign's manifest is not at hand{where}: give --manifest to list the raw files."
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise InputDataError(f"cannot read the manifest ({exc})", path=path, hint="give the campaign's manifest.toml") \
            from exc
    tests = data.get("test", [])
    if not isinstance(tests, list) or not all(isinstance(t, dict) for t in tests):
        raise InputDataError("key 'test' must be an array of tables", path=path, hint="see docs/contract.md §2")
    folder = path.parent
    names = {"manifest.toml" if path.name == "manifest.toml" else path.name}
    campaign = data.get("campaign") if isinstance(data.get("campaign"), dict) else {}
    outside = campaign.get("files_outside") is True
    for t in tests:
        check_test_id(t.get("id"), path=path)
        for k in ("can_log", "lapdaq", "weather"):
            if t.get(k):  # only files of the campaign folder are read and hashed (unless it says otherwise)
                inside_folder(folder, str(t[k]), what=f"{k} file of test {t['id']}", path=path,
                              allow_outside=outside)
                names.add(str(t[k]))
    hashes = []
    for name in sorted(names):
        f = folder / name if name != path.name else path
        shown = f"{folder.name}/{name}"
        hashes.append(R.FileHash(path=shown, sha256=artifacts.sha256_of(f), size_bytes=f.stat().st_size)
                      if f.is_file() else R.FileHash(path=shown, sha256=None))
    info = tuple({"id": str(t.get("id", "")), "kind": str(t.get("kind", "")), "cycle": t.get("cycle"),
                  "date": None if t.get("date") is None else str(t.get("date"))} for t in tests)
    return info, tuple(hashes), None


def _config_path(kind: str, name: str) -> Path | None:
    try:
        return resolve_dbc(name) if kind == "dbc" else resolve(kind, name)
    except ConfigError:
        return None


def _shown(path: Path) -> str:
    root = configs_root().resolve()
    try:
        return "configs/" + path.resolve().relative_to(root).as_posix()
    except ValueError:
        return path.name


def _configs(study, infos: list[R.ArtifactInfo]) -> tuple[R.FileHash, ...]:
    """Every config the report and the artifacts name, with the configs those name in turn, hashed."""
    users: dict[tuple[str, str], set] = {}
    paths: dict[tuple[str, str], Path | None] = {}
    todo = [(kind, p, "report") for kind, p in study.configs]
    for a in infos:
        for key, kind in R.CONFIG_KEYS.items():
            value = a.config.get(key)
            for name in ([value] if isinstance(value, str) else value if isinstance(value, list) else []):
                if isinstance(name, str) and name:
                    todo.append((kind, name, a.path))
    seen = set()
    while todo:
        kind, ref, user = todo.pop()
        path = ref if isinstance(ref, Path) else _config_path(kind, ref)
        ident = (kind, _shown(path) if path else f"configs/{kind}/{ref}")
        users.setdefault(ident, set()).add(user)
        paths[ident] = path
        if path is None or (kind, path) in seen:
            continue
        seen.add((kind, path))
        if path.suffix == ".toml":
            try:
                data = tomllib.loads(path.read_text(encoding="utf-8"))
            except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
                continue
            for key, sub in _CONFIG_REFS.items():
                if isinstance(data.get(key), str):
                    todo.append((sub, data[key], ident[1]))
    return tuple(R.FileHash(path=shown, kind=kind, sha256=artifacts.sha256_of(paths[(kind, shown)])
                            if paths[(kind, shown)] else None, used_by=tuple(sorted(users[(kind, shown)])))
                 for kind, shown in sorted(users))


def _software() -> tuple[tuple[str, str], ...]:
    out = [("fmtvproc", __version__), ("python", platform.python_version())]
    for name in R.PACKAGES:
        try:
            out.append((name, importlib.metadata.version(name)))
        except importlib.metadata.PackageNotFoundError:
            out.append((name, "not installed"))
    return tuple(out)


@dataclass(frozen=True)
class ReportResult:
    report: R.Report  # the sections, their status and what is missing
    summary: dict  # what ``fmtvproc --json report`` prints
    index: Path  # index.html
    markdown: Path  # summary.md
    figures: int  # figures embedded
    artifacts: int  # artifacts listed


def run(campaign: str | None = None, build: Path | None = None, *, out: Path | None = None,
        study_tables: str = "study_tables", manifest: Path | None = None) -> ReportResult:
    """The report of the build folder ``build`` (default: the ``campaign``'s) into ``out`` (default
    ``<build>/report``): ``index.html`` and ``summary.md``, beside the ``study_tables`` config's figures, with the
    hashes of the raw files ``manifest`` names (default: the campaign's manifest)."""
    paths = campaign_paths(campaign)
    build_dir = build if build is not None else paths.build_dir
    if not build_dir.is_dir():
        raise UsageError("build folder not found", path=build_dir, hint=_PIPELINE_HINT)
    out_dir = out if out is not None else (paths.stage_dir("report") if build is None else build_dir / "report")
    parquet = _files(build_dir, ".parquet", out_dir)
    if not parquet:
        raise UsageError("no fmtvproc artifact in the build folder", path=build_dir, hint=_PIPELINE_HINT)
    study = load_study_tables(study_tables)
    infos = [_artifact_info(rel, p) for rel, p in parquet]
    tables = {}
    for key, (rel, schema, _) in R.TABLES.items():
        path = build_dir / rel
        if path.is_file():
            tables[key] = artifacts.read_table(path, schema=schema)
    figures = tuple(R.Figure(rel, _read_png(p)) for rel, p in _files(build_dir, ".png", out_dir))
    if manifest is None:
        manifest = paths.manifest if build is None else campaign_paths(build_dir.name).manifest
    tests, raw, raw_note = _manifest(manifest)
    name = paths.name if build is None else build_dir.name
    label = f"build/{build_dir.name}" if build_dir.resolve().parent.name == "build" else build_dir.name
    try:  # the summary links the figures only where the link stays inside the build folder
        out_dir.resolve().relative_to(build_dir.resolve())
        prefix = Path(os.path.relpath(build_dir.resolve(), out_dir.resolve())).as_posix()
        prefix = "" if prefix == "." else f"{prefix}/"
    except ValueError:
        prefix = None
    inputs = R.ReportInputs(campaign=name, build_label=label, tables=tables, artifacts=tuple(infos),
                            figures=figures, manifest_tests=tests, raw_files=raw, raw_note=raw_note,
                            configs=_configs(study, infos), software=_software(), study_label=_shown(study.path),
                            figure_link_prefix=prefix)
    rep = R.build_report(inputs, study, __version__)
    page, summary_md = RR.render_html(rep), RR.render_markdown(rep)
    index = atomic_write(out_dir / "index.html", lambda fh: fh.write(page.encode("utf-8")), make_parents=True)
    md = atomic_write(out_dir / "summary.md", lambda fh: fh.write(summary_md.encode("utf-8")), make_parents=True)
    info = rep.summary()
    summary = {"campaign": name, "build": str(build_dir), "index_html": str(index), "summary_md": str(md),
               "artifacts": len(infos), **info}
    return ReportResult(report=rep, summary=summary, index=index, markdown=md, figures=len(figures),
                        artifacts=len(infos))
