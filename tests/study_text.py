"""Parse the published tables and figures out of the reference study text, for tests.

Config tests compare our TOML files against *the study itself* (shared/reference/fmtv_amt_fuel_economy_study.txt),
not against a second copy of our own numbers, so a typo made while transcribing the study into a config cannot
hide by being repeated in the test. Every value here is read from the text with regexes anchored on the figure
caption, table header or section heading next to it; nothing numeric is hard-coded. Values are returned as
printed (floats as floats). Any mismatch raises ValueError naming what could not be found.
"""

import functools
import os
import re
from pathlib import Path

STUDY_FILE = "fmtv_amt_fuel_economy_study.txt"
_NUM = r"-?\d+(?:\.\d+)?"


def study_path() -> Path | None:
    """The study text: $FMTVPROC_SHARED/reference/..., else <repo>/../shared/reference/...; None if absent."""
    env = os.environ.get("FMTVPROC_SHARED")
    shared = Path(env) if env else Path(__file__).resolve().parents[1].parent / "shared"
    path = shared / "reference" / STUDY_FILE
    return path if path.is_file() else None


@functools.lru_cache(maxsize=1)
def _text() -> str:
    path = study_path()
    if path is None:
        raise FileNotFoundError(f"study text {STUDY_FILE} not found (set FMTVPROC_SHARED to the shared directory)")
    return path.read_text(encoding="utf-8").replace("\r\n", "\n")


def _grab(pattern: str, text: str, what: str) -> tuple[str, ...]:
    """Groups of the single match of `pattern` in `text`."""
    found = list(re.finditer(pattern, text, re.MULTILINE))
    if len(found) != 1:
        raise ValueError(f"study text: expected one match for {what} ({pattern!r}), found {len(found)}")
    return found[0].groups()


def _section(num: str, next_num: str) -> str:
    """Text of section `num` (e.g. "6.1") up to the heading of section `next_num`."""
    text = _text()
    start = re.search(rf"^{re.escape(num)}\. [A-Z]", text, re.MULTILINE)
    end = start and re.compile(rf"^{re.escape(next_num)}\. [A-Z]", re.MULTILINE).search(text, start.end())
    if not end:
        raise ValueError(f"study text: could not find section {num} (ending at section {next_num})")
    return text[start.start():end.start()]


def _region(caption: str, header: str, what: str) -> list[list[str]]:
    """Tab-split rows between the last `header` line before the unique `caption` line and that caption."""
    text = _text()
    caps = list(re.finditer(caption, text, re.MULTILINE))
    if len(caps) != 1:
        raise ValueError(f"study text: expected one caption for {what} ({caption!r}), found {len(caps)}")
    heads = list(re.finditer(header, text[:caps[0].start()], re.MULTILINE))
    if not heads:
        raise ValueError(f"study text: no table header {header!r} before the caption of {what}")
    start = text.find("\n", heads[-1].start()) + 1
    body = text[start:caps[0].start()]
    if re.search(r"^Figure \d+", body, re.MULTILINE):
        raise ValueError(f"study text: another figure caption lies between the header and caption of {what}")
    return [[c.strip() for c in line.split("\t")] for line in body.splitlines() if "\t" in line]


def _float(cell: str, what: str) -> float:
    if not re.fullmatch(_NUM, cell.replace(",", "")):
        raise ValueError(f"study text: {what}: expected a number, got {cell!r}")
    return float(cell.replace(",", ""))


def _decimals(cell: str) -> int:
    return len(cell.partition(".")[2])


def wot_table() -> list[tuple[float, float, float]]:
    """Figure 4, WOT performance: (speed [rpm], power [bhp], torque [lb.ft]) rows."""
    rows = _region(r"^Figure 4\W.*Engine performance data", r"^ENGINE SPEED-RPM\tENGINE POWER-BHP\t", "Figure 4")
    out = [tuple(_float(c, "Figure 4") for c in row) for row in rows]
    if not out or any(len(r) != 3 for r in out):
        raise ValueError(f"study text: Figure 4 rows are not (rpm, bhp, lb.ft) triples: {rows!r}")
    return out


def engine_spec() -> dict:
    """Figure 3, C7 engine specifications."""
    rows = _region(r"^Figure 3\W.*Engine specifications", r"^FMTV M1078 engine specifications:", "Figure 3")
    body = "\n".join("\t".join(r) for r in rows)
    (disp,) = _grab(r"^Displacement\tL\t(\S+)", body, "Figure 3 displacement")
    (inertia,) = _grab(r"^Moment of Inertia\tkg\.m2\t(\S+)", body, "Figure 3 moment of inertia")
    lo, hi = _grab(r"^Idle engine spd\tRPM\t(\d+)-(\d+)", body, "Figure 3 idle speed")
    (top,) = _grab(r"^Max engine spd\tRPM\t(\S+)", body, "Figure 3 max speed")
    return {"displacement_l": float(disp), "inertia_kgm2": float(inertia),
            "idle_rpm": (float(lo), float(hi)), "max_rpm": float(top)}


def gear_table(figure: int) -> list[dict]:
    """Figures 5 (Allison), 6 (ZF), 7 (Eaton): label, ratio, step (None for first gear), inertia_kgm2, efficiency.

    In Figure 7 each step is printed on its own line between two gear rows; it belongs to the lower row.
    """
    if figure not in (5, 6, 7):
        raise ValueError(f"gear_table: figure must be 5, 6 or 7, not {figure}")
    what = f"Figure {figure}"
    rows = _region(rf"^Figure {figure}\W.*transmission gear ratio detail", r"^Gear #\t", what)
    gears, pending = [], None
    for cells in rows:
        row = (cells + [""] * 5)[:5]
        if not row[0] and not row[1]:  # Eaton: step line between two gear rows
            pending = _float(row[2], f"{what} step line")
            continue
        printed = _float(row[2], f"{what} step") if row[2] else None
        if printed is not None and pending is not None:
            raise ValueError(f"study text: {what} gear {row[0]} has two steps")
        gears.append({"label": row[0], "ratio": _float(row[1], f"{what} ratio"),
                      "step": printed if printed is not None else pending,
                      "inertia_kgm2": _float(row[3], f"{what} inertia"),
                      "efficiency": _float(row[4], f"{what} efficiency")})
        pending = None
    if not gears or gears[0]["step"] is not None or any(g["step"] is None for g in gears[1:]):
        raise ValueError(f"study text: {what}: expected a step on every gear but the first: {gears!r}")
    return gears


def allison_experimental_schedule(copy: int = 1) -> dict:
    """The Allison 3700SP Shift Scheduling table [kph]: copy 1 in §4.4 (before Fig 13), copy 2 before Fig 28."""
    captions = {1: r"^Figure 13: Example 2nd to 3rd gear up-shift", 2: r"^Figure 28: base Allison shift schedule"}
    if copy not in captions:
        raise ValueError(f"allison_experimental_schedule: copy must be 1 or 2, not {copy}")
    what = f"Allison 3700SP shift scheduling table (copy {copy})"
    rows = _region(captions[copy], r"^Allison 3700SP Shift Scheduling$", what)
    out: dict = {"up": {}, "down": {}}
    if len(rows) % 2 or not rows:
        raise ValueError(f"study text: {what}: expected event/speed row pairs: {rows!r}")
    for events, speeds in zip(rows[::2], rows[1::2], strict=True):
        if events[0] != "Shift Event" or not re.fullmatch(r"Veh[ _]Spd \[kph\]", speeds[0]):
            raise ValueError(f"study text: {what}: unexpected rows {events!r} / {speeds!r}")
        for event, speed in zip(events[1:], speeds[1:], strict=True):
            kind, a, b = _grab(r"^(up|down) (\d+)-(\d+)$", event, f"{what} event {event!r}")
            if speed != "skip":
                out[kind][(int(a), int(b))] = _float(speed, f"{what} {event}")
    return out


def optimized_schedule(figure: int) -> dict:
    """Optimized shift points, Figures 37, 39, 41, 48, 50: {"up"/"down": {(a, b): (kph, rpm or None)}, "decimals"}.

    "decimals" maps (kind, a, b) to the printed decimal places of (kph, rpm) (rpm None for Figure 37, which has
    no rpm column), for rounding tolerances. Figures 48/50 number the Eaton's ten gears 1..10 (Lo-Lo = 1).
    """
    what = f"Figure {figure}"
    if figure == 37:
        rows = _region(r"^Figure 37: Allison shift schedule optimization - tabular",
                       r"^shift event\tkph\tshift event\tkph", what)
        cells = [(m[3], m[1], m[2], m[4], None) for row in rows
                 for m in re.finditer(r"(\d+)-(\d+) (up|down)\t(\S+)", "\t".join(row))]
        expected = sum(len(r) // 2 for r in rows)
    elif figure in (39, 41, 48, 50):
        rows = _region(rf"^Figure {figure}: .*shift schedule optimization - tabular",
                       r"^iteration #\d+\tshift event\tkph\tRPM", what)
        cells = [m.groups() for row in rows
                 if (m := re.search(r"(?:^|\t)([ud])(\d+)-(\d+)\t(\S+)\t(\S+)\t?$", "\t".join(row)))]
        expected = len(rows)
    else:
        raise ValueError(f"optimized_schedule: figure must be 37, 39, 41, 48 or 50, not {figure}")
    if not cells or len(cells) != expected:
        raise ValueError(f"study text: {what}: could not parse every shift event row: {rows!r}")
    out: dict = {"up": {}, "down": {}, "decimals": {}}
    for k, a_txt, b_txt, kph, rpm in cells:
        kind, a, b = {"u": "up", "d": "down"}.get(k, k), int(a_txt), int(b_txt)
        if b - a != (1 if kind == "up" else -1) or (a, b) in out[kind]:
            raise ValueError(f"study text: {what}: odd or repeated shift event {kind} {a}-{b}")
        out[kind][(a, b)] = (_float(kph, what), None if rpm is None else _float(rpm, what))
        out["decimals"][(kind, a, b)] = (_decimals(kph), None if rpm is None else _decimals(rpm))
    return out


def road_load_61() -> dict:
    """§6.1 road-load terms: A [N], B [N/kph], C [N/kph²]."""
    a, b, c = _grab(rf"\$A=({_NUM})\$ \[N\], \$B=({_NUM})\$ \[N/kph\], \$C=({_NUM})\$", _section("6.1", "6.2"),
                    "§6.1 road load A, B, C")
    return {"A": float(a), "B": float(b), "C": float(c)}


def effective_mass_text() -> dict:
    """§5.2.2 moment-of-inertia paragraph: linear mass, rotating inertia, rolling radius, effective mass."""
    m, inertia, rr, me = _grab(r"linear mass of (\d+) kg, a combined rotational mass of ([\d.]+) \[kg-m[^\]]*\], "
                               r"and an effective wheel rolling radius of (\d+) mm; the total calculated mass of "
                               r"the vehicle is (\d+) kg", _section("5.2.2", "6"), "§5.2.2 effective mass")
    return {"linear_mass_kg": int(m), "rotating_inertia_kgm2": float(inertia),
            "rolling_radius_mm": int(rr), "effective_mass_kg": int(me)}


def axle_loads() -> dict:
    """Figure 2: {"CLUB"/"GR5E": {A_mm, B_mm, front_kg, rear_kg, total_kg}, "max_payload_kg": ...}."""
    rows = _region(r"^Figure 2 - Exterior dimensions", r"^WEIGHT RATING\tDISTANCES \(mm\)\t", "Figure 2")
    if not rows or rows[0][1:] != ["A", "B", "Front", "Rear", "Total"]:
        raise ValueError(f"study text: Figure 2: unexpected column header {rows[:1]!r}")
    keys = ("A_mm", "B_mm", "front_kg", "rear_kg", "total_kg")
    out: dict = {r[0]: dict(zip(keys, (int(_float(c, "Figure 2")) for c in r[1:]), strict=True)) for r in rows[1:]}
    (payload,) = _grab(r"^MAX Payload: ([\d,]+) kg$", _text(), "Figure 2 max payload")
    out["max_payload_kg"] = int(payload.replace(",", ""))
    return out


def coastdown_times(figure: int) -> list[tuple[str, float, float]]:
    """Figures 24/25 (the "coast down comparison" ones): (run, experimental [s], analytical [s]); avg rows skipped."""
    if figure not in (24, 25):
        raise ValueError(f"coastdown_times: figure must be 24 or 25, not {figure}")
    what = f"Figure {figure} coast down comparison"
    rows = _region(rf"^Figure {figure}: \S+ coast down comparison", r"^Runs, \d+-\d+-\d{4}\tExperimental", what)
    out = [(r[0], _float(r[1], what), _float(r[2], what)) for r in rows if re.fullmatch(r"run\d+", r[0])]
    if not out or any(r[0] and not re.fullmatch(r"run\d+|[Aa]vg_\S+", r[0]) for r in rows):
        raise ValueError(f"study text: {what}: unexpected rows {rows!r}")
    return out


def fuel_figures() -> dict:
    """§6.4 model vs experiment, §4.4 experimental spread [mi/gal, %], and Figure 52 {"fig52_fuel_g": {name: g}}."""
    mg, mmpg, eg, empg = _grab(r"analytical result of ([\d.]+) grams translates to ([\d.]+) mi/gal and the "
                               r"experimental average of ([\d.]+) grams translates to ([\d.]+) mi/gal",
                               _section("6.4", "7"), "§6.4 fuel figures")
    spread = _grab(r"average fuel economy for the seven tests was ([\d.]+) mi/gal with a minimum of ([\d.]+) mi/gal "
                   r"and maximum of ([\d.]+) mi/gal\. The resulting standard deviation is ([\d.]+) mi/gal & "
                   r"coefficient of variation \(COV\) of ([\d.]+)%", _section("4.4", "4.5"), "§4.4 fuel spread")
    rows = _region(r"^Figure 52: Fuel consumption comparison \W revised FDR \W tabular",
                   r"^Shft Schd\tFuel Used \[g\]\t", "Figure 52")
    out = {"model_g": float(mg), "model_mpg": float(mmpg), "exp_g": float(eg), "exp_mpg": float(empg)}
    out.update(zip(("mean_mpg", "min_mpg", "max_mpg", "std_mpg", "cov_pct"), map(float, spread), strict=True))
    out["fig52_fuel_g"] = {r[0]: _float(r[1], "Figure 52") for r in rows}
    return out


def bsfc_regression() -> dict:
    """Appendix 1 fuel-rate regression [kg/h]: signed coefficients and their terms in printed order, S, R-Sq [%]."""
    (appendix,) = _grab(r"(?s)^ *APPENDIX 1$(.*?)^ *APPENDIX 2$", _text(), "Appendix 1")
    (expr,) = _grab(r"FR_trans \(kg/hr\) = (.*?)\$\$", appendix, "Appendix 1 regression equation")
    term = r"([+-]) (\d+\.\d+)(?: ([A-Za-z][\w^*]*))?"
    if not re.fullmatch(rf"{term}(?: {term})*", expr.strip()):
        raise ValueError(f"study text: Appendix 1: cannot read the regression equation {expr!r}")
    terms = re.findall(term, expr)
    s, rsq, rsq_adj = _grab(r"^S = ([\d.]+) R-Sq = ([\d.]+)% R-Sq\(adj\) = ([\d.]+)%", appendix, "Appendix 1 S/R-Sq")
    return {"coefficients": [float(sign + value) for sign, value, _ in terms],
            "terms": [name or "1" for _, _, name in terms],
            "S": float(s), "rsq_pct": float(rsq), "rsq_adj_pct": float(rsq_adj)}


def fdr_text() -> dict:
    """§7.3 final drive ratio derivation: N/V [rpm/kph], unit constant, ratios, R_R [mm], first-gear N/V."""
    sec = _section("7.3", "8")
    g = functools.partial(_grab, text=sec)
    k, nv = g(r"\\frac\{N\}\{V\} = \\frac\{\(([\d.]+)\) \* R_\{TOTAL\}\}\{R_R\} = ([\d.]+) \\left", what="N/V")
    (last,) = g(r"R_\{TRANSMISSION\} \(last_gear_average\) = ([\d.]+)\$\$", what="last gear average")
    (tc,) = g(r"R_\{TRANSFER_CASE\} = ([\d.]+)\$\$", what="transfer case ratio")
    (rear,) = g(r"R_\{REAR_T\.C\.\} = ([\d.]+)\$\$", what="rear transfer case ratio")
    (rr,) = g(r"R_R = (\d+) \[mm\]", what="rolling radius")
    (fd,) = g(r"= R_\{FINAL_DRIVE\} = ([\d.]+)\$\$", what="final drive ratio")
    fd2, rear2, comb = g(r"R_\{GT-DRIVE_FINALDRIVE\} = R_\{FINAL_DRIVE\} \* R_\{REAR_T\.C\.\} = ([\d.]+) \* ([\d.]+) "
                         r"= ([\d.]+)\$\$", what="GT-Drive combined final drive")
    if (fd2, rear2) != (fd, rear):
        raise ValueError(f"study text: §7.3 combined final drive uses {fd2} * {rear2}, not {fd} * {rear}")
    (revised,) = g(r"final drive was adjusted up to a value of ([\d.]+) ", what="revised final drive")
    nv_a, fdr, nv_e, nv_z = g(r"with Allison has a first gear N/V of (\d+)\. With the ([\d.]+) FDR the Eaton would "
                              r"have a first gear N/V of (\d+) and the ZF would have a first gear N/V of (\d+);",
                              what="first gear N/V")
    if fdr != revised:
        raise ValueError(f"study text: §7.3 first-gear N/V quoted for FDR {fdr}, not the revised {revised}")
    return {"nv": float(nv), "k": float(k), "last_gear": float(last), "transfer_case": float(tc),
            "rear_tc": float(rear), "rr_mm": int(rr), "fd": float(fd), "combined": float(comb),
            "fd_revised": float(revised), "nv_first": {"Allison": int(nv_a), "Eaton": int(nv_e), "ZF": int(nv_z)}}


_WORDS = {"one": 1, "two": 2, "three": 3, "four": 4, "five": 5, "six": 6, "seven": 7, "eight": 8, "nine": 9,
          "ten": 10}


def _count(word: str, what: str) -> int:
    if word.lower() not in _WORDS:
        raise ValueError(f"study text: {what}: expected a number word, got {word!r}")
    return _WORDS[word.lower()]


def _flat(text: str) -> str:
    """Text with line breaks and page-break blank lines folded into single spaces (sentences run across them)."""
    return re.sub(r"\s+", " ", text)


def coastdown_average(figure: int) -> tuple[str, float]:
    """Figures 24/25: the printed average row (label, analytical [s])."""
    if figure not in (24, 25):
        raise ValueError(f"coastdown_average: figure must be 24 or 25, not {figure}")
    what = f"Figure {figure} coast down comparison"
    rows = _region(rf"^Figure {figure}: \S+ coast down comparison", r"^Runs, \d+-\d+-\d{4}\tExperimental", what)
    avg = [r for r in rows if re.fullmatch(r"[Aa]vg_\S+", r[0])]
    if len(avg) != 1 or len(avg[0]) < 3 or avg[0][1]:
        raise ValueError(f"study text: {what}: expected one average row with an empty experimental cell: {avg!r}")
    return avg[0][0], _float(avg[0][2], what)


def coastdown_text() -> dict:
    """§6.1 timed window [kph] and §4.5 minimum runs per day."""
    hi, lo = _grab(r"coast-down time comparisons from (\d+) kph to (\d+) kph", _flat(_section("6.1", "6.2")),
                   "§6.1 timed window")
    (runs,) = _grab(r"with a minimum of (\d+) consecutive runs performed each day", _flat(_section("4.5", "5")),
                    "§4.5 minimum runs per day")
    return {"window_hi_kph": float(hi), "window_lo_kph": float(lo), "min_runs_per_day": int(runs)}


def fuel_economy_text() -> dict:
    """§4.4 fuel-economy statistics: tests, outlier, and the statistics without it [mi/gal, %]."""
    sec = _flat(_section("4.4", "4.5"))
    (n,) = _grab(r"average fuel economy for the (\w+) tests was", sec, "§4.4 number of tests")
    (outlier,) = _grab(r"One of the data sets, (\d{6}_\d{4}), was somewhat of an outlier", sec, "§4.4 outlier")
    n6, mean6, std6, cov6 = _grab(r"average fuel economy for just the (\w+) tests was ([\d.]+) mi/gal with a standard "
                                  r"deviation of ([\d.]+) mi/gal and coefficient of variation \(COV\) of ([\d.]+)%",
                                  sec, "§4.4 statistics without the outlier")
    return {"tests": _count(n, "§4.4 tests"), "outlier_test": outlier, "without_outlier_tests": _count(n6, "§4.4"),
            "without_outlier_mean_mpg": float(mean6), "without_outlier_std_mpg": float(std6),
            "without_outlier_cov_pct": float(cov6)}


def bsfc_filter_text() -> dict:
    """§4.4 BSFC steps 1-6: rows after each filter, kept %, thresholds, rounding order, terms, R-sq [%]."""
    sec = _flat(_section("4.4", "4.5"))
    g = functools.partial(_grab, text=sec)
    (combined,) = g(r"one large database containing ([\d,]+) lines of data", what="step 1 rows")
    (order,) = g(r"Rounding functions were applied, (\d)rd order was final choice", what="step 2 rounding")
    cutoff, rate = g(r"%TQ was the most appropriate filtering term with a cut-off derivative of ([\d.]+)\. This "
                     r"reduced the data set size to ([\d,]+) lines", what="step 3")
    min_tq, rows_tq = g(r"Torque values less than (\d+)% were removed .*? This further reduced the data set size to "
                        r"([\d,]+) lines", what="step 4")
    max_v, rows_v, kept = g(r"all speeds of (\d+) kph and above were removed from the data set\. This finally reduced "
                            r"the data set size to ([\d,]+) lines ~ (\d+) % of original", what="step 5")
    terms, rsq = g(r"resulting in a (\w+) term polynomial with an Rsq of ([\d.]+)%", what="step 6")

    def num(s):
        return int(s.replace(",", ""))

    return {"rows_combined": num(combined), "rows_after_torque_rate": num(rate), "rows_after_min_torque": num(rows_tq),
            "rows_after_max_speed": num(rows_v), "kept_pct": float(kept), "derivative_decimals": int(order),
            "torque_rate_cutoff_as_printed": float(cutoff), "min_torque_pct": float(min_tq),
            "max_speed_kph": float(max_v), "terms": _count(terms, "step 6 terms"), "r_squared_pct": float(rsq)}


def shift_text() -> dict:
    """§4.4 shift schedule: the test it was mined from, and the table's 'skip' events (copy 1)."""
    (test,) = _grab(r"Data from experimental test (\d{6}_\d{4}) was selected", _flat(_section("4.4", "4.5")),
                    "§4.4 shift schedule test")
    rows = _region(r"^Figure 13: Example 2nd to 3rd gear up-shift", r"^Allison 3700SP Shift Scheduling$",
                   "Allison shift scheduling table")
    skipped = [event for events, speeds in zip(rows[::2], rows[1::2], strict=True)
               for event, speed in zip(events[1:], speeds[1:], strict=True) if speed == "skip"]
    return {"source_test": test, "skipped": skipped}


def correlation_text() -> dict:
    """§6.4: end-of-cycle difference [g], the 200-300 s window [s], and whether the torque difference was resolved."""
    sec = _flat(_section("6.4", "7"))
    (diff,) = _grab(r"The end of cycle difference between experimental and baseline analytical model is (\d+) grams",
                    sec, "§6.4 end-of-cycle difference")
    lo, hi = _grab(r"significantly different slopes in the (\d+) to (\d+) second range", sec, "§6.4 window")
    _grab(r"(Despite significant efforts this torque difference was not resolved)", sec, "§6.4 not resolved")
    return {"end_of_cycle_difference_g": float(diff), "unresolved_window_s": (float(lo), float(hi)), "resolved": False}


def amt_text() -> dict:
    """Abstract and §7.2/§7.3 AMT gains: average reductions [%] and mi/gal improvements."""
    (abstract,) = _grab(r"(?s)ABSTRACT(.*?)^1\. INTRODUCTION", _text(), "abstract")
    abstract = _flat(abstract)
    avg_base, _ = _grab(r"demonstrated an average ([\d.]+)% or ~ ([\d.]+) mi/gal improvement", abstract,
                        "abstract base-axle average")
    avg_fdr, mpg_fdr = _grab(r"produced similar results of approximately (\d+)% or ([\d.]+) mi/gal improvement",
                             abstract, "abstract revised-FDR average")
    zf, eaton = _grab(r"This translates to ([\d.]+) mi/gal improvement with the ZF and ([\d.]+) mi/gal improvement "
                      r"with the Eaton", _flat(_section("7.2", "7.3")), "§7.2 mi/gal")
    s73 = _flat(_section("7.3", "8"))
    both, rough = _grab(r"the ZF and Eaton both produced a (\d+)% improvement in fuel consumption\. This translates "
                        r"to roughly ([\d.]+) mi/gal", s73, "§7.3 revised-FDR gain")
    if float(both) != float(avg_fdr) or float(rough) != float(mpg_fdr):
        raise ValueError(f"study text: §7.3 ({both} %, {rough} mi/gal) and the abstract ({avg_fdr} %, {mpg_fdr}) "
                         "disagree")
    return {"average_reduction_base_axle_pct": float(avg_base), "average_reduction_revised_fd_pct": float(avg_fdr),
            "mpg_gain_mpg": {"zf_opt": float(zf), "eaton_opt": float(eaton), "zf_fdr": float(rough),
                             "eaton_fdr": float(rough)}}


def figure52_rows() -> dict:
    """Figure 52 as printed: {name: (fuel [g], Δ fuel [g] or None, % difference or None)}."""
    rows = _region(r"^Figure 52: Fuel consumption comparison \W revised FDR \W tabular",
                   r"^Shft Schd\tFuel Used \[g\]\t", "Figure 52")
    out = {}
    for r in rows:
        delta = None if r[2] == "-" else _float(r[2], "Figure 52 delta")
        pct = None if r[3] == "-" else _float(r[3].rstrip("%"), "Figure 52 %")
        out[r[0]] = (_float(r[1], "Figure 52 fuel"), delta, pct)
    return out
