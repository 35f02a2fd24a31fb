"""``fmtvproc report``: one self-contained HTML page and a Markdown summary of a campaign's build, beside the
study's published figures (docs/report.md); the work is ``fmtvproc.stages.report``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from fmtvproc.cli.output import OPTIONS, emit


def report(
    build: Annotated[Path | None, typer.Argument(help="build folder (default build/<campaign>)")] = None,
    out: Annotated[Path | None, typer.Option("--out", help="output folder (default <build>/report)")] = None,
    study_tables: Annotated[str, typer.Option("--study-tables", help="the study's figures (configs/report) or a "
                                              ".toml path")] = "study_tables",
    manifest: Annotated[Path | None, typer.Option("--manifest", help="the campaign's manifest.toml, for the raw "
                                                  "files' hashes (default: the campaign's)")] = None,
):
    """Write <build>/report/index.html (one self-contained page: every table beside the study's figures, every
    figure embedded, provenance) and summary.md (the same tables). Sections whose stage has not run say so."""
    from fmtvproc.stages import report as S

    res = S.run(OPTIONS.campaign, build, out=out, study_tables=study_tables, manifest=manifest)
    lines = [f"report: {res.index} ({res.figures} figures, {res.artifacts} artifacts)", f"summary: {res.markdown}"]
    lines += [f"  {s.title}: {s.status}" for s in res.report.sections]
    lines += [f"  {m}" for m in res.summary["missing"]]
    emit(res.summary, lines)
