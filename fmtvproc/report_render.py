"""The campaign report's pages (docs/report.md): a :class:`fmtvproc.report.Report` rendered as one self-contained
HTML page (:func:`render_html`: the CSS, every figure inline at its own width and captioned with what it shows and
the study figure it answers) and as a Markdown summary (:func:`render_markdown`).

Pure: a report in, text out; the same report gives the same bytes.
"""

from __future__ import annotations

import base64
import html
import re

from fmtvproc.report import PARTIAL, PRESENT, Report, Table

#: what each figure of a build shows and the study figure it answers: (path pattern, caption, study figure); the
#: pattern's named groups fill the caption. A figure no pattern matches is captioned by its path.
FIGURE_CAPTIONS = (
    (r"params/coastdown/runs_(?P<day>[^/]+)\.png",
     "The coast-down runs of {day}, a panel each: drag against speed, the measured M_e · deceleration (red where "
     "filtered out) and the fit's total, mechanical, aerodynamic and gravitational parts", "study Appendix 3"),
    (r"params/coastdown/(?P<day>[^/]+)_run(?P<run>\d+)\.png",
     "Coast-down {day}, run {run}: raw and processed speed, and the drag split into its parts", "study Appendix 3"),
    (r"params/coastdown/check_(?P<day>[^/]+)\.png",
     "Experimental against analytical coast-down of every checked run of {day}, a panel each: the measured speed "
     "against time, the run re-simulated at its own conditions with the fitted road load, and the still-air coast "
     "at standard conditions; the check's window marked", "study Figures 26/27"),
    (r"params/coastdown/drag_(?P<day>[^/]+)\.png",
     "Mechanical and aerodynamic drag against speed of every run of {day} at standard conditions (zero yaw, still "
     "air), with the day's pooled fit and the selected one", "study Appendix 4"),
    (r"params/bsfc_map\.png",
     "The fitted fuel map: BSFC [g/kWh] contours over engine speed and torque; hatched cells extrapolated, dotted "
     "cells the idle and overrun rules, grey dots the steady-state points of the fit", "study Figure 12"),
    (r"params/bsfc_residuals\.png",
     "The fuel-rate regression's residuals: normal probability, against the fitted value, histogram, against "
     "the order", "study Appendix 1"),
    (r"params/figures/shift_histograms\.png",
     "Vehicle speed at every shift, a histogram per gear pair with its mean", "study Figures 13/14, Appendix 2"),
    (r"params/figures/shift_schedule\.png",
     "The shift map mined from the tests: the gear against vehicle speed, stepping up at the upshift speeds and "
     "down at the downshift speeds (mean ± SD, count), the model config's schedule dashed", "study Figure 28"),
    (r"params/fuel_economy\.png",
     "Fuel economy per drive-cycle test with the campaign's mean ± SD; red, the test Grubbs' test finds an "
     "outlier; dashed, the mean without the most extreme test", "study §4.4"),
    (r"params/figures/gear_comparison\.png",
     "Gear position over the cycle, measured against simulated, with the speed trace", "study Figure 29"),
    (r"params/figures/converter\.png",
     "The torque converter from the tests' launches: torque ratio and capacity factor against speed ratio, the "
     "samples, the fit with its 95 % band where the data cover it, and the configs' assumed curve",
     "study Figure 20"),
    (r"gap/cumulative_fuel\.png",
     "Cumulative fuel over the cycle: the tests' mean meter reading against the model before and after the "
     "accepted effects, their difference, and the first test's engine torque against the model's; shaded, the "
     "windows where the mean fuel-rate residual changes significantly", "study Figure 34"),
    (r"gap/regions\.png",
     "Where the fuel gap lies: model − measured fuel by speed band, gear and phase, before and after the accepted "
     "effects, as a share of the measured fuel (regions.parquet)", "no study figure: the study gives the 200–300 s "
     "window only"),
    (r"gap/engine_traces\.png",
     "Engine speed and torque of the first test against time: the truck, the model driven over the cycle, and the "
     "model on the measured speed with the accepted effects", "study Figures 30–33"),
    (r"gap/cycle_alignment\.png",
     "The drive cycle's speed trace, and each test's measured speed moved onto it by the cycle start found in its "
     "data, with the start and the speed RMSE", "study Figure 8"),
    (r"sim/variants/fuel_(?P<cycle>[^/]+)\.png",
     "End-of-cycle fuel of every variant over {cycle}, and its fuel-mass reduction against the baseline with the "
     "95 % band, the study's values beside them", "study Figures 43, 44, 51, 52"),
    (r"sim/variants/cumulative_fuel_(?P<cycle>[^/]+)\.png",
     "Cumulative fuel of every variant over {cycle}", "study Figures 42, 43, 51"),
    (r"sim/variants/optimizer_(?P<variant>[^/]+)\.png",
     "Shift-schedule optimization of {variant}: the cycle fuel against each shift point's speed in the last "
     "sweep, relative to the point's best, with the chosen speed and the flat band",
     "study Figures 35–41, 47–50"),
    (r"sim/variants/road_load_power_(?P<variant>[^/]+)\.png",
     "Road-load power and the wheel power available in top gear against speed, {variant}", "study Figures 45/46"),
    (r"sim/variants/tornado_(?P<cycle>[^/]+)\.png",
     "Which assumption moves each AMT's fuel reduction over {cycle} how much: every assumption at its 2.5 and "
     "97.5 % values, the joint 95 % band and the study's figure", "no study figure: the study gives no band"),
)


def figure_caption(path: str) -> tuple[str, str]:
    """(what the figure shows, the study figure it answers) for a figure's path in the build; unknown: (path, "")."""
    for pattern, caption, study in FIGURE_CAPTIONS:
        m = re.fullmatch(pattern, path)
        if m:
            return caption.format(**m.groupdict()), study
    return path, ""


def png_width_px(data: bytes) -> int | None:
    """A PNG's width from its header (None: not a PNG)."""
    if data[:8] != b"\x89PNG\r\n\x1a\n" or data[12:16] != b"IHDR":
        return None
    return int.from_bytes(data[16:20], "big")


# ---------------------------------------------------------------------------------------------------------------
# rendering
# ---------------------------------------------------------------------------------------------------------------
CSS = """
body{font-family:"DejaVu Sans",Helvetica,Arial,sans-serif;margin:0 auto;max-width:1500px;padding:1em 2em;
color:#1b1f24;background:#ffffff;line-height:1.35}
h1{border-bottom:3px solid #1f5f99;padding-bottom:.2em}h2{margin-top:1.8em;border-bottom:1px solid #c8d1db}
h3{font-size:1.02em;margin:1.2em 0 .3em}
nav ol{columns:3;background:#f3f6f9;padding:.6em 2em;border-radius:4px}
table{border-collapse:collapse;margin:.3em 0 .6em;font-size:.86em}
th,td{border:1px solid #c8d1db;padding:.2em .5em;vertical-align:top;text-align:left}
th{background:#e4ebf2}tr:nth-child(even) td{background:#f7f9fb}
td.num{text-align:right;font-variant-numeric:tabular-nums;white-space:nowrap}
.status{display:inline-block;padding:.05em .5em;border-radius:3px;font-size:.8em;color:#fff;margin-left:.5em}
.present{background:#2e7d32}.partial{background:#b26a00}.missing{background:#9e2a2b}
.notrun{color:#9e2a2b}.tnote{font-size:.85em;color:#4a5561;margin:0 0 .8em}
figure{margin:.8em 0 1.2em;border:1px solid #c8d1db;padding:.5em;background:#fafbfc;max-width:100%;
box-sizing:border-box;width:fit-content}
figure img{max-width:100%;height:auto;display:block}figcaption{font-size:.85em;color:#4a5561;margin-top:.4em}
figcaption code{font-size:.9em}
code{background:#eef2f6;padding:0 .25em;border-radius:2px}
details{margin:.4em 0}summary{cursor:pointer;font-weight:bold}
""".strip()

_NUMERIC = re.compile(r"^[+\-−]?[\d,]*\.?\d+(?:e[+-]?\d+)?(?: \([+\-]?[\d.]+ %\))?$|^—$")


def figure_anchor(path: str) -> str:
    return "fig-" + re.sub(r"[^A-Za-z0-9]+", "-", path).strip("-")


def _inline(text: str) -> str:
    """Escape, then show `backticks` as code."""
    parts = str(text).split("`")
    return "".join(f"<code>{html.escape(p)}</code>" if i % 2 else html.escape(p) for i, p in enumerate(parts))


def _html_table(t: Table) -> str:
    head = "".join(f"<th>{html.escape(c)}</th>" for c in t.columns)
    rows = []
    for row in t.rows:
        cells = "".join(f'<td class="num">{html.escape(c)}</td>' if _NUMERIC.match(c) else f"<td>{_inline(c)}</td>"
                        for c in row)
        rows.append(f"<tr>{cells}</tr>")
    body = f"<table><thead><tr>{head}</tr></thead><tbody>{''.join(rows)}</tbody></table>"
    note = f'<p class="tnote">{_inline(t.note)}</p>' if t.note else ""
    if t.collapsed:
        return f"<details><summary>{html.escape(t.title)} ({len(t.rows)} rows)</summary>{body}{note}</details>"
    return f"<h3>{html.escape(t.title)}</h3>{body}{note}"


def _html_figure(path: str, data: bytes) -> str:
    """A figure at its own size up to the page's width, captioned with what it shows, the study figure it
    answers and its file."""
    caption, study = figure_caption(path)
    width = png_width_px(data)
    size = f' width="{width}"' if width else ""
    text = html.escape(caption) if caption != path else ""
    if study:
        text += f" ({html.escape(study)})"
    text += (". " if text else "") + f"<code>{html.escape(path)}</code>"
    return (f'<figure id="{figure_anchor(path)}"><img alt="{html.escape(caption)}"{size} '
            f'src="data:image/png;base64,{base64.b64encode(data).decode("ascii")}"><figcaption>{text}</figcaption>'
            "</figure>")


def _status_class(status: str) -> str:
    return {PRESENT: "present", PARTIAL: "partial"}.get(status, "missing")


def render_html(report: Report) -> str:
    """One self-contained page: inline CSS, every figure a base64 data URI, no script, no external resource."""
    out = ["<!DOCTYPE html>", '<html lang="en">', "<head>", '<meta charset="utf-8">',
           '<meta name="viewport" content="width=device-width, initial-scale=1">',
           f"<title>{html.escape(report.title)}</title>", f"<style>{CSS}</style>", "</head>", "<body>",
           f"<h1>{html.escape(report.title)}</h1>",
           f"<p>Build folder <code>{html.escape(report.build_label)}</code>, fmtvproc {html.escape(report.version)}."
           "</p>", "<nav><ol>"]
    for s in report.sections:
        out.append(f'<li><a href="#sec-{s.key}">{html.escape(s.title)}</a> '
                   f'<span class="status {_status_class(s.status)}">{html.escape(s.status)}</span></li>')
    out.append("</ol></nav>")
    by_path = {f.path: f.data for f in report.figures}
    shown: set[str] = set()
    for s in report.sections:
        out.append(f'<section id="sec-{s.key}"><h2>{html.escape(s.title)}'
                   f'<span class="status {_status_class(s.status)}">{html.escape(s.status)}</span></h2>')
        out += [f'<p class="notrun">{_inline(m)}</p>' for m in s.missing]
        out += [f"<p>{_inline(p)}</p>" for p in s.paragraphs]
        out += [_html_table(t) for t in s.tables]
        for path in s.figures:
            if path in shown:  # a figure two sections claim is embedded once
                out.append(f'<p>Figure: <a href="#{figure_anchor(path)}">{html.escape(path)}</a></p>')
                continue
            shown.add(path)
            out.append(_html_figure(path, by_path[path]))
        out.append("</section>")
    out += ["</body>", "</html>", ""]
    return "\n".join(out)


def _md_text(text: str) -> str:
    """Text for Markdown with HTML markup outside `code` spans escaped (a test id or cycle name is data, never
    markup: ``<script>`` in a manifest must not become a script in summary.md)."""
    parts = str(text).split("`")
    return "`".join(p if i % 2 else html.escape(p, quote=False) for i, p in enumerate(parts))


def _md_cell(text: str) -> str:
    return _md_text(text).replace("\\", "\\\\").replace("|", "\\|").replace("\n", " ")


def _md_table(t: Table) -> list[str]:
    lines = [f"**{_md_cell(t.title)}**", "", "| " + " | ".join(_md_cell(c) for c in t.columns) + " |",
             "|" + "|".join("---" for _ in t.columns) + "|"]
    lines += ["| " + " | ".join(_md_cell(c) for c in row) + " |" for row in t.rows]
    if t.note:
        lines += ["", f"_{_md_cell(t.note)}_"]
    return lines + [""]


def render_markdown(report: Report) -> str:
    """The same sections and tables as Markdown; figures as links relative to the summary's folder."""

    def link(path: str) -> str:
        prefix = report.figure_link_prefix
        return f"`{path}`" if prefix is None else f"[{path}]({prefix}{path})"

    out = [f"# {_md_text(report.title)}", "", f"Build folder `{report.build_label}`, fmtvproc {report.version}.",
           ""]
    out += [f"- {_md_text(s.title)}: {_md_text(s.status)}" for s in report.sections]
    out.append("")
    for s in report.sections:
        out += [f"## {_md_text(s.title)}", "", f"Status: {_md_text(s.status)}", ""]
        out += [f"> {_md_text(m)}" for m in s.missing] + ([""] if s.missing else [])
        out += [p for par in s.paragraphs for p in (_md_text(par), "")]
        for t in s.tables:
            out += _md_table(t)
        for path in s.figures:
            caption, study = figure_caption(path)
            text = _md_text(caption if caption != path else "") + (f" ({_md_text(study)})" if study else "")
            if report.figure_link_prefix is None:
                out += [(f"{text}: " if text else "") + f"`{path}`", ""]
            else:
                out += [f"![{_md_cell(caption)}]({report.figure_link_prefix}{path})", "",
                        f"_{text}._ {link(path)}" if text else link(path), ""]
    return "\n".join(out).rstrip("\n") + "\n"
