"""Campaign identity and data safety (issue 19): every stage reads the campaign's identity from its own tables,
writes only into that campaign's build folder (or where --out says), never lets part of a campaign or a
non-default option replace the pipeline's results, and answers bad input with one error line, never a traceback
or a wrong number. Each test reproduces a case the issue found."""

from __future__ import annotations

import contextlib
import io
import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from fmtvproc import artifacts
from fmtvproc import report as R
from fmtvproc import report_render as RR
from fmtvproc.cli.main import run
from fmtvproc.decode.manifest import load_manifest
from fmtvproc.errors import InputDataError

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "sample_logs" / "fmtv_m1078_2009"
CYCLE_TESTS = ["021709_0003", "021709_0005"]


def _fmtvproc(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "fmtvproc.cli.main", *map(str, args)], capture_output=True,
                          text=True, cwd=cwd)


def _one_error_line(proc, *needles):
    """Exit 2, one line on stderr starting 'error:' and holding every needle, no traceback."""
    err = proc.stderr.strip()
    assert proc.returncode == 2, (proc.returncode, err)
    assert "Traceback" not in err and len(err.splitlines()) == 1 and err.startswith("error:"), err
    for n in needles:
        assert n in err, (n, err)
    return err


def _campaign(dest: Path, name: str, tests: list[str], *, rename: dict | None = None) -> Path:
    """A copy of the sample campaign named ``name`` holding only ``tests`` (ids renamed by ``rename``), its raw
    files copied, so the repository's sample is never touched."""
    folder = dest / name
    folder.mkdir(parents=True)
    text = (SAMPLE / "manifest.toml").read_text()
    head, *blocks = text.split("[[test]]")
    keep = [b for b in blocks if re.search(r'id\s*=\s*"([^"]+)"', b)[1] in tests]
    body = head.replace('name = "fmtv_m1078_2009"', f'name = "{name}"') + "".join("[[test]]" + b for b in keep)
    for old, new in (rename or {}).items():
        body = body.replace(f'id = "{old}"', f'id = "{new}"')
    (folder / "manifest.toml").write_text(body)
    for b in keep:
        for f in re.findall(r'= "([^"]+\.(?:blf|gz|csv|log|txt|asc|trc)[^"]*)"', b):
            if not (folder / f).exists():
                shutil.copy(SAMPLE / f, folder / f)
    return folder


def _write_manifest(folder: Path, test_lines: str, campaign_extra: str = "") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    shutil.copy(SAMPLE / "021709_0003.blf", folder / "021709_0003.blf")
    path = folder / "manifest.toml"
    path.write_text('[campaign]\nname = "t"\nvehicle = "fmtv_m1078_a1r"\ndbc = "fmtv_j1939"\ntrack = "apg_oval"\n'
                    f'{campaign_extra}\n[[test]]\n{test_lines}\n')
    return path


# --- ids and file names: nothing outside the campaign's folders ---------------------------------------------

@pytest.mark.parametrize("bad_id", ["../../../../elsewhere/x", "*", "a/b", ".hidden", "", "x" * 65, "a b"])
def test_a_test_id_that_could_be_a_path_or_a_glob_is_refused(tmp_path, bad_id):
    path = _write_manifest(tmp_path / "c", f'id = {json.dumps(bad_id)}\nkind = "drive_cycle"\n'
                                           'can_log = "021709_0003.blf"\ncycle = "ftp72"')
    with pytest.raises(InputDataError, match="is not a valid id") as exc:
        load_manifest(path)
    assert "letters, digits" in exc.value.message()


def test_valid_ids_load(tmp_path):
    path = _write_manifest(tmp_path / "c", 'id = "A-1.b_2"\nkind = "drive_cycle"\ncan_log = "021709_0003.blf"')
    assert load_manifest(path).tests[0].id == "A-1.b_2"


@pytest.mark.parametrize("name", ["/tmp/021709_0003.blf", "../021709_0003.blf", "sub/../../021709_0003.blf"])
def test_a_raw_file_outside_the_campaign_folder_is_refused_unless_allowed(tmp_path, name):
    outside = tmp_path / "021709_0003.blf"
    shutil.copy(SAMPLE / "021709_0003.blf", outside)
    name = str(outside) if name.startswith("/") else name
    test = f'id = "a"\nkind = "drive_cycle"\ncan_log = "{name}"'
    for folder in ("c", "d"):
        (tmp_path / folder / "sub").mkdir(parents=True)
    with pytest.raises(InputDataError, match="lies outside the campaign folder"):
        load_manifest(_write_manifest(tmp_path / "c", test))
    allowed = load_manifest(_write_manifest(tmp_path / "d", test, "files_outside = true"))
    assert allowed.tests[0].can_log.resolve() == outside.resolve()


def test_a_link_inside_the_campaign_folder_is_a_file_of_the_campaign(tmp_path):
    path = _write_manifest(tmp_path / "c", 'id = "a"\nkind = "drive_cycle"\ncan_log = "link.blf"')
    (path.parent / "link.blf").symlink_to(SAMPLE / "021709_0003.blf")
    assert load_manifest(path).tests[0].can_log.name == "link.blf"


def test_the_report_hashes_no_file_outside_the_campaign(tmp_path, capsys):
    path = _write_manifest(tmp_path / "c", 'id = "a"\nkind = "drive_cycle"\ncan_log = "/etc/hostname"')
    build = tmp_path / "build"
    _decoded_like(build / "decoded" / "a.parquet")
    assert run(["report", str(build), "--manifest", str(path)]) == 2
    assert "lies outside the campaign folder" in capsys.readouterr().err


@pytest.mark.parametrize("value, needle", [('"north"', "'north'"), ("nan", "nan"), ("inf", "inf")])
def test_a_vane_offset_that_is_no_angle_is_refused(tmp_path, value, needle):
    path = _write_manifest(tmp_path / "c", 'id = "a"\nkind = "drive_cycle"\ncan_log = "021709_0003.blf"',
                           f"[installation]\nvane_offset_deg = {value}\n")
    with pytest.raises(InputDataError, match="vane_offset_deg' must be a finite number") as exc:
        load_manifest(path)
    assert needle in exc.value.message()


def test_the_bus_of_a_test_is_the_tests_or_the_campaigns(tmp_path):
    """`bus` (issue 21): a test's own, else the campaign's, else None (the bus carrying the DBC's messages);
    a number and its text are the same bus; anything else is refused naming the key."""
    test = 'id = "a"\nkind = "drive_cycle"\ncan_log = "021709_0003.blf"'
    assert load_manifest(_write_manifest(tmp_path / "c", test)).tests[0].bus is None
    assert load_manifest(_write_manifest(tmp_path / "d", test, "bus = 2")).tests[0].bus == "2"
    assert load_manifest(_write_manifest(tmp_path / "e", test + '\nbus = "can1"', "bus = 2")).tests[0].bus == "can1"
    with pytest.raises(InputDataError, match="key 'test\\[0\\].bus' must be a bus"):
        load_manifest(_write_manifest(tmp_path / "f", test + "\nbus = true"))


def test_decode_reads_the_manifests_bus(tmp_path, capsys):
    """The manifest's bus reaches the decode: the sample's BLF has bus 1 only, so bus 7 is refused with the
    log's buses named, and nothing is written."""
    path = _write_manifest(tmp_path / "c", 'id = "a"\nkind = "drive_cycle"\ncan_log = "021709_0003.blf"\nbus = 7')
    capsys.readouterr()
    assert run(["decode", str(path), "--out", str(tmp_path / "b")]) == 2
    err = capsys.readouterr().err
    assert "no frames on bus '7'" in err and "'1'" in err
    assert not (tmp_path / "b" / "decoded" / "a.parquet").exists()


def test_clearing_a_tests_old_runs_touches_no_other_tests_runs(tmp_path):
    """Old coast-down runs are found by exact name, never by a glob built from the id (an id '*' once deleted
    every other test's runs)."""
    from fmtvproc.stages.decode import runs_of as _runs_of

    names = ["a_run01.parquet", "a_run02.csv", "ab_run01.parquet", "a_run01.parquet.tmp", "a_runx.parquet",
             "b_run01.parquet", "x.a_run01.parquet"]
    for n in names:
        (tmp_path / n).write_text("")
    assert [p.name for p in _runs_of(tmp_path, "a")] == ["a_run01.parquet", "a_run02.csv"]
    assert _runs_of(tmp_path, "*") == [] and _runs_of(tmp_path / "none", "a") == []


# --- campaign identity --------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def two_campaigns(tmp_path_factory):
    """Two campaigns side by side with the same test ids (the first with a coast-down test too), and a third whose
    ids the default campaign's manifest does not know, each decoded into a build folder of its own (--out)."""
    root = tmp_path_factory.mktemp("two")
    out = {}
    for name, tests, rename in (("truck_a", [*CYCLE_TESTS, "021709_0020"], None), ("truck_b", CYCLE_TESTS, None),
                                ("other_ids", CYCLE_TESTS, {t: f"x-{t}" for t in CYCLE_TESTS})):
        folder = _campaign(root / "raw", name, tests, rename=rename)
        build = root / "build" / f"{name}_build"
        assert run(["decode", str(folder / "manifest.toml"), "--out", str(build)]) == 0
        out[name] = build
    return out


def test_decoded_tables_carry_their_manifests_identity(two_campaigns):
    """``decode --out DIR`` writes the manifest's [campaign] name (not DIR's), and what later stages need of the
    manifest: cycle, kind, date, vehicle, track and the manifest's hash."""
    build = two_campaigns["other_ids"]
    art = artifacts.read_table(build / "decoded" / "x-021709_0003.parquet")
    cfg = art.config
    manifest = build.parents[1] / "raw" / "other_ids" / "manifest.toml"
    assert cfg["campaign"] == "other_ids" and cfg["test"] == "x-021709_0003"
    assert (cfg["cycle"], cfg["kind"], cfg["date"]) == ("ftp72", "drive_cycle", "2009-02-17")
    assert (cfg["vehicle"], cfg["track"]) == ("fmtv_m1078_a1r", "apg_oval")
    assert cfg["manifest_sha256"] == artifacts.sha256_of(manifest)
    assert art.table["campaign"].unique().tolist() == ["other_ids"]


def test_gap_takes_each_tests_cycle_from_its_decoded_table(two_campaigns):
    """Tests whose ids the default campaign's manifest does not name were once dropped ('the manifest names no
    cycle'); the cycle now travels with the table."""
    from fmtvproc.stages.gap import read_tests

    files = sorted((two_campaigns["other_ids"] / "decoded").glob("*.parquet"))
    tests, used, _, configs = read_tests(files, None)
    assert [m.test for m in tests] == ["x-021709_0003", "x-021709_0005"]
    assert {m.cycle.name for m in tests} == {"ftp72"} and used == files
    assert {c["campaign"] for c in configs} == {"other_ids"}


def test_a_stage_writes_into_the_build_folder_of_the_campaign_it_read(two_campaigns):
    """Two campaigns with the same ids: economy given one campaign's tables (no --campaign) writes into that
    campaign's build folder with its name, and the other campaign's results stay as they were."""
    a, b = two_campaigns["truck_a"], two_campaigns["truck_b"]
    assert run(["economy", *sorted(str(f) for f in (a / "decoded").glob("*.parquet"))]) == 0
    before = (a / "params" / "fuel_economy.parquet").read_bytes()
    assert run(["economy", str(b / "decoded" / "*.parquet")]) == 0
    art_b = artifacts.read_table(b / "params" / "fuel_economy.parquet")
    assert art_b.table["campaign"].unique().tolist() == ["truck_b"]
    assert (a / "params" / "fuel_economy.parquet").read_bytes() == before
    assert artifacts.read_table(a / "params" / "fuel_economy.parquet").table["campaign"].unique().tolist() == \
        ["truck_a"]


def test_tables_of_two_campaigns_are_refused(two_campaigns, tmp_path, capsys):
    mixed = [two_campaigns["truck_a"] / "decoded" / "021709_0003.parquet",
             two_campaigns["truck_b"] / "decoded" / "021709_0005.parquet"]
    assert run(["economy", *map(str, mixed), "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "of campaign 'truck_b'" in err and "'truck_a'" in err and not list(tmp_path.iterdir())


def test_part_of_a_campaign_never_replaces_its_results(two_campaigns, tmp_path):
    """``fmtvproc shifts <one decoded test>`` once replaced the campaign's whole shift schedule."""
    build = two_campaigns["truck_a"]
    one = build / "decoded" / "021709_0003.parquet"
    proc = _fmtvproc("shifts", one)
    _one_error_line(proc, "1 of the tables", str(build / "params"), "--out")
    assert not (build / "params" / "shift_schedule.parquet").exists()
    assert _fmtvproc("shifts", one, "--out", tmp_path / "one").returncode == 0
    assert (tmp_path / "one" / "shift_schedule.parquet").is_file()
    _one_error_line(_fmtvproc("shifts", build / "decoded" / "*.parquet", "--test", "021709_0003"), "--test")


@pytest.mark.parametrize("args, needle", [
    (["bsfc", "--min-torque", "20"], "--min-torque"),
    (["gap", "--no-fitted"], "--no-fitted"),
    (["variants", "--draws", "0", "--no-fitted"], "--draws, --no-fitted"),
    (["coastdown", "--use", "calmest"], "--use"),
])
def test_a_non_default_option_never_replaces_the_pipelines_result(two_campaigns, args, needle):
    """Results of options the pipeline does not use go where --out says: make and batch would otherwise take
    them as the campaign's current results."""
    build = two_campaigns["truck_a"]
    stage, *rest = args
    inputs = [] if stage == "variants" else [build / ("runs" if stage == "coastdown" else "decoded") / "*.parquet"]
    campaign = ["--campaign", str(build.parents[1] / "raw" / "truck_a")] if stage == "variants" else []
    _one_error_line(_fmtvproc(*campaign, stage, *inputs, *rest), needle, "give --out")


def test_shifts_needs_a_gearbox_when_the_table_names_no_vehicle(tmp_path):
    """Tables decoded from bare CAN logs name no vehicle: shifts once fell back to the study's truck."""
    build = tmp_path / "files"
    assert run(["decode", str(SAMPLE / "021709_0003.blf"), "--dbc", "fmtv_j1939", "--out", str(build)]) == 0
    proc = _fmtvproc("shifts", build / "decoded" / "021709_0003.parquet", "--out", tmp_path / "p")
    _one_error_line(proc, "names no vehicle", "--transmission")
    proc = _fmtvproc("gap", build / "decoded" / "021709_0003.parquet", "--out", tmp_path / "g", "--cycle", "ftp72",
                     "--no-fitted")
    _one_error_line(proc, "name no vehicle", "--model")  # never the study's truck in its place
    proc = _fmtvproc("gap", build / "decoded" / "021709_0003.parquet", "--out", tmp_path / "g", "--cycle", "ftp72",
                     "--no-fitted", "--model", "fmtv_allison_baseline")
    _one_error_line(proc, "name no track", "--track")


def test_coastdown_csv_runs_carry_their_vehicle_and_track(tmp_path):
    """``fmtvproc coastdown runs/*.csv`` once needed --vehicle and --track although the campaign named both."""
    from fmtvproc.stages.coastdown import read_run

    folder = _campaign(tmp_path / "raw", "cd", ["021709_0020"])
    build = tmp_path / "build"
    assert run(["decode", str(folder / "manifest.toml"), "--out", str(build), "--csv"]) == 0
    csv = sorted((build / "runs").glob("*.csv"))
    assert csv
    _, cfg = read_run(csv[0])
    assert (cfg["vehicle"], cfg["track"], cfg["campaign"]) == ("fmtv_m1078_a1r", "apg_oval", "cd")


# --- the report's Markdown is data, not markup --------------------------------------------------------------

def test_summary_md_escapes_markup_from_ids_and_names():
    evil = "<script>alert(1)</script><img src=x onerror=alert(2)>"
    table = R.Table(title=f"Tests {evil}", columns=("test", "cycle"), rows=((evil, f"`{evil}`"),))
    section = R.Section(key="k", title=evil, status="PRESENT", paragraphs=(f"test {evil}",), tables=(table,))
    md = RR.render_markdown(R.Report(title=f"fmtvproc report: {evil}", campaign="c", build_label="b", version="0",
                                    sections=(section,)))
    outside_code = re.sub(r"`[^`]*`", "", md)
    assert "<script>" not in outside_code and "<img" not in outside_code
    assert "&lt;script&gt;" in md and f"`{evil}`" in md  # a code span shows the text as it is, unrendered


# --- bad input: one error line, never a traceback or a wrong number ------------------------------------------

def _decoded_like(path: Path, n: int = 200, **changes) -> Path:
    t = np.arange(n) * 0.1
    table = pd.DataFrame({"time_s": t, "vehicle_speed_kph": 30 + 10 * np.sin(t / 5),
                          "engine_speed_rpm": 1200 + 300 * np.sin(t / 7), "engine_torque_actual_pct": 40 + 0 * t,
                          "engine_torque_rate_pct_per_s": 0 * t, "fuel_flow_kgph": 12 + 0 * t,
                          "fuel_rate_lph": 14 + 0 * t})
    for k, v in changes.items():
        table[k] = v
    if path.suffix == ".csv":
        table.to_csv(path, index=False)
    else:
        artifacts.write_table(table, path, schema="decoded/1", config={"test": "x", "kind": "drive_cycle"})
    return path


@pytest.mark.parametrize("stage", ["bsfc", "economy", "gap"])
@pytest.mark.parametrize("case, needle", [
    ("backwards", "time_s goes from"),
    ("one_row", "1 row(s)"),
    ("text", "holds 'abc'"),
])
def test_broken_samples_are_one_error_naming_the_row(tmp_path, stage, case, needle):
    n = 1 if case == "one_row" else 200
    path = tmp_path / "decoded" / "x.csv"
    path.parent.mkdir()
    if case == "backwards":
        t = np.arange(n) * 0.1
        t[57] = 1.0
        _decoded_like(path, n, time_s=t)
    elif case == "text":
        speed = (30 + np.zeros(n)).astype(object)
        speed[12] = "abc"
        _decoded_like(path, n, vehicle_speed_kph=speed)
    else:
        _decoded_like(path, n)
    extra = ["--cycle", "ftp72", "--track", "apg_oval", "--no-fitted", "--params", tmp_path] if stage == "gap" else []
    proc = _fmtvproc(stage, path, "--out", tmp_path / "out", *extra)
    err = proc.stderr.strip()
    assert "Traceback" not in err and needle in err, err
    assert proc.returncode == 2 and err.splitlines()[-1].startswith("error:"), err
    if case == "backwards":
        assert "line 59" in err  # row 57 is the file's line 59 (the header is line 1)
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").rglob("*.parquet"))


def test_economy_refuses_a_speed_it_cannot_integrate(tmp_path, capsys):
    """All-NaN speed once gave 0 km and 'mi/gal NaN' with exit 0."""
    path = _decoded_like(tmp_path / "decoded" / "x.parquet", vehicle_speed_kph=np.nan)
    assert run(["economy", str(path), "--out", str(tmp_path / "o")]) == 2
    assert "vehicle_speed_kph holds no value" in capsys.readouterr().err
    half = np.where(np.arange(200) < 100, 30.0, np.nan)
    path = _decoded_like(tmp_path / "decoded" / "x.parquet", vehicle_speed_kph=half)
    assert run(["economy", str(path), "--out", str(tmp_path / "o")]) == 2
    assert "missing in 50 % of the samples (first at t = 10.0 s)" in capsys.readouterr().err


def test_a_weather_file_with_only_its_header_is_one_error(tmp_path):
    from fmtvproc.decode.weather import read_weather

    path = tmp_path / "w.csv"
    path.write_text((SAMPLE / "weather_20090217.csv").read_text().splitlines()[0] + "\n")
    with pytest.raises(InputDataError, match="no station sample after the header"):
        read_weather(path)


def test_synth_refuses_an_existing_campaign_before_any_work(tmp_path):
    (tmp_path / "c").mkdir()
    (tmp_path / "c" / "manifest.toml").write_text("")
    buf = io.StringIO()
    with contextlib.redirect_stderr(buf):
        assert run(["synth", str(tmp_path / "c")]) == 2
    assert "exists and is not an empty folder" in buf.getvalue()


def test_a_figure_folder_that_cannot_be_written_is_one_error_and_no_target(two_campaigns, tmp_path):
    """The figures are written before the tables make looks at: a figure that cannot be written (here its folder
    is a file; a read-only or full disk ends the same way) stops the step with one error line and leaves no new
    table behind that make would take as current."""
    out = tmp_path / "p"
    out.mkdir()
    (out / "figures").write_text("not a folder")
    proc = _fmtvproc("shifts", two_campaigns["truck_b"] / "decoded" / "*.parquet", "--out", out)
    _one_error_line(proc, "shift_histograms.png", "cannot create the file")
    assert not list(out.glob("*.parquet")) and not list(out.glob(".*"))


def test_gap_on_a_table_without_speed_or_fuel_is_one_error(tmp_path):
    """All-NaN data once ended in a ZeroDivisionError."""
    common = ["--out", tmp_path / "g", "--cycle", "ftp72", "--track", "apg_oval", "--no-fitted", "--params", tmp_path]
    path = _decoded_like(tmp_path / "decoded" / "x.parquet", vehicle_speed_kph=np.nan)
    _one_error_line(_fmtvproc("gap", path, *common), "vehicle_speed_kph holds 0 values of 200 samples")
    path = _decoded_like(tmp_path / "decoded" / "x.parquet", fuel_flow_kgph=np.nan, fuel_rate_lph=np.nan)
    _one_error_line(_fmtvproc("gap", path, *common), "neither fuel_rate_lph (ECU) nor fuel_flow_kgph")


def _lapdaq_text(columns: str = "Time [s],WindSpeed [Hz],WindVane [V],FuelFlow [kg/h],LapDist [m]") -> list[str]:
    import gzip

    lines = gzip.decompress((SAMPLE / "021709_0003_lapdaq.csv.gz").read_bytes()).decode().splitlines()
    head = [i for i, line in enumerate(lines) if not line.startswith("#")][0]
    keep = [lines[head].split(",").index(c) for c in columns.split(",")]
    return lines[:head] + [",".join(row.split(",")[k] for k in keep) for row in lines[head:head + 101]]


def test_a_lapdaq_file_cut_mid_line_loses_that_line_and_says_so(tmp_path):
    from fmtvproc.decode.lapdaq import read_lapdaq

    lines = _lapdaq_text()
    lines[-1] = lines[-1].rsplit(",", 2)[0]  # the recorder stopped inside the last line
    path = tmp_path / "l.csv"
    path.write_text("\n".join(lines) + "\n")
    rec = read_lapdaq(path)
    assert len(rec.table) == 99 and np.isfinite(rec.table.to_numpy(float)).all()
    assert rec.warnings == (f"line {len(lines)} is cut short (3 of 5 fields): dropped",)


def test_a_lapdaq_file_without_the_fuel_meter_is_said_at_decode(tmp_path):
    from fmtvproc.decode.lapdaq import read_lapdaq

    path = tmp_path / "l.csv"
    path.write_text("\n".join(_lapdaq_text("Time [s],WindSpeed [Hz],WindVane [V],LapDist [m]")) + "\n")
    rec = read_lapdaq(path)
    assert "fuel_flow_kgph" not in rec.table
    assert len(rec.warnings) == 1 and rec.warnings[0].startswith("no FuelFlow (the fuel meter: bsfc cannot use")


def test_a_dbc_without_a_message_the_stages_need_is_said_at_decode(tmp_path):
    """A DBC without EEC1 once decoded without a word; the stages then each refused the test later."""
    text = (REPO / "configs" / "dbc" / "fmtv_j1939.dbc").read_text()
    start = text.index("BO_ 2364540158 EEC1:")
    end = text.index("BO_ ", start + 4)
    dbc = tmp_path / "no_eec1.dbc"
    dbc.write_text(text[:start] + text[end:])
    proc = _fmtvproc("decode", SAMPLE / "021709_0003.blf", "--dbc", dbc, "--out", tmp_path / "b")
    assert proc.returncode == 0, proc.stderr
    warned = [line for line in proc.stderr.splitlines() if "in the log (" in line]
    assert any("no engine_speed_rpm in the log (PGN 61444 SPN 190, channel map fmtv_m1078): bsfc, gap cannot use "
               "this test" in w for w in warned), warned
    assert not any("vehicle_speed_kph" in w or "fuel_rate_lph" in w for w in warned), warned


@pytest.mark.parametrize("stamp", ["1" + "0" * 39 + ".000000", "12345678901234567890123456789012345.5",
                                   "5000000000.000000"])
def test_an_absurd_candump_timestamp_is_a_bad_line(tmp_path, stamp):
    """33+ digit stamps once overflowed the bulk parser; a stamp past 2100 is no time either: a bad line, named,
    or skipped and counted with --skip-bad."""
    good = [f"({1.0 + 0.01 * i:.6f}) can0 18FEF100#FF0000FFFFFFFFFF" for i in range(50)]
    path = tmp_path / "x.log"
    path.write_text("\n".join([*good[:10], f"({stamp}) can0 18FEF100#FF0000FFFFFFFFFF", *good[10:]]) + "\n")
    proc = _fmtvproc("decode", path, "--dbc", "fmtv_j1939", "--out", tmp_path / "b")
    _one_error_line(proc, f"{path}:11: timestamp", "is not a time", "--skip-bad")
    from fmtvproc.canlog.read import read_log

    frames, report = read_log(path, skip_bad=True)
    assert len(frames) == 50 and report.bad_lines_skipped == 1 and report.first_bad == 11


def test_a_bare_log_without_ec1_takes_the_engine_it_is_given_and_says_when_it_assumes(tmp_path):
    """Issue 20: a bare CAN log's N·m took the study's cat_c7 reference torque and friction silently where the log
    has no EC1 / EEC3. Without --engine it still does, with a warning that names what was assumed and the option;
    with --engine (here cat_c7 with a 2000 N·m reference) the brake torque is (SPN 513 / 100) x 2000 − friction,
    computed here by hand from the frames; --engine with a manifest is a usage error."""
    import json

    from fmtvproc import artifacts

    # EEC1 (PGN 61444): 50 % actual torque (byte 3, offset -125), 1000 rpm (bytes 4-5, 0.125 rpm/bit); CCVS
    # (PGN 65265): 40 km/h (bytes 2-3, 1/256 km/h per bit)
    frames = []
    for i in range(300):
        frames.append(f"({1.0 + 0.01 * i:.6f}) can0 0CF00400#FFFFAF401FFFFFFF")
        if i % 10 == 0:
            frames.append(f"({1.0 + 0.01 * i + 0.005:.6f}) can0 18FEF100#FF0028FFFFFFFFFF")
    path = tmp_path / "bare.log"
    path.write_text("\n".join(frames) + "\n")
    engine_text = (REPO / "configs" / "engines" / "cat_c7.toml").read_text()
    assert "value = 1169.0" in engine_text
    mine = tmp_path / "my_engine.toml"
    mine.write_text(engine_text.replace('name = "cat_c7"', 'name = "my_engine"').replace("value = 1169.0",
                                                                                         "value = 2000.0"))
    plain = _fmtvproc("--json", "decode", path, "--dbc", "fmtv_j1939", "--out", tmp_path / "a")
    assert plain.returncode == 0, plain.stderr
    warned = [json.loads(line)["warning"] for line in plain.stderr.splitlines()]
    assert any("reference torque and friction from the engine config cat_c7" in w and "--engine" in w
               for w in warned), warned
    given = _fmtvproc("--json", "decode", path, "--dbc", "fmtv_j1939", "--engine", mine, "--out", tmp_path / "b")
    assert given.returncode == 0, given.stderr
    assert not any("--engine" in json.loads(line)["warning"] for line in given.stderr.splitlines())
    a = artifacts.read_table(tmp_path / "a" / "decoded" / "bare.parquet").table
    b = artifacts.read_table(tmp_path / "b" / "decoded" / "bare.parquet").table
    ok = np.isfinite(a.engine_torque_nm.to_numpy()) & (a.engine_speed_rpm.to_numpy() == 1000.0)
    assert ok.sum() >= 25  # 3 s at 10 Hz
    friction_1000 = 67.4  # cat_c7's friction curve at 1000 rpm
    assert np.allclose(a.engine_torque_nm.to_numpy()[ok], 0.50 * 1169.0 - friction_1000)
    assert np.allclose(b.engine_torque_nm.to_numpy()[ok], 0.50 * 2000.0 - friction_1000)
    _one_error_line(_fmtvproc("decode", REPO / "sample_logs" / "fmtv_m1078_2009" / "manifest.toml", "--engine",
                              mine, "--out", tmp_path / "c"), "--engine is for CAN log files")


def test_the_frames_a_decode_does_not_read_are_named(tmp_path):
    """Issue 21: remote, error and CAN FD frames were counted by the readers but not said, and the 11-bit frames
    the J1939 decode never reads were not counted at all. A candump log with 2 remote frames, 1 CAN FD frame and 3
    11-bit frames beside its J1939 traffic: one warning for the skipped kinds with their counts, one for the
    11-bit frames; the log without them warns of neither."""
    good = [f"({1.0 + 0.01 * i:.6f}) can0 18FEF100#FF0028FFFFFFFFFF" for i in range(50)]
    odd = ["(1.101) can0 0CF00400#R", "(1.102) can0 123#R", "(1.103) can0 18FEF100##1" + "00" * 12,
           "(1.104) can0 123#0102", "(1.105) can0 7DF#0201", "(1.106) can0 123#03"]
    path = tmp_path / "mixed.log"
    path.write_text("\n".join([*good[:10], *odd, *good[10:]]) + "\n")
    proc = _fmtvproc("decode", path, "--dbc", "fmtv_j1939", "--out", tmp_path / "a")
    assert proc.returncode == 0, proc.stderr
    warned = proc.stderr.splitlines()
    assert "warning: mixed.log: skipped 2 remote, 1 CAN FD frame(s): the decode reads classic data frames only" \
        in warned, warned
    assert any(w.startswith("warning: mixed.log: 3 11-bit frame(s) not decoded: J1939 is 29-bit") for w in warned)
    clean = tmp_path / "clean.log"
    clean.write_text("\n".join(good) + "\n")
    proc = _fmtvproc("decode", clean, "--dbc", "fmtv_j1939", "--out", tmp_path / "b")
    assert proc.returncode == 0 and "frame(s)" not in proc.stderr, proc.stderr


def test_warnings_under_json_are_json_lines_on_stderr(tmp_path):
    """Issue 23: under --json every stderr line is a JSON object (a script parses stderr line by line): a skipped
    bad line is ``{"warning": ...}`` naming the file and the line, the summary stays alone on stdout; without
    --json the same warning is text."""
    import json

    good = [f"({1.0 + 0.01 * i:.6f}) can0 18FEF100#FF0000FFFFFFFFFF" for i in range(50)]
    path = tmp_path / "x.log"
    path.write_text("\n".join([*good[:10], "(1.2) can0 not-a-frame", *good[10:]]) + "\n")
    proc = _fmtvproc("--json", "decode", path, "--dbc", "fmtv_j1939", "--skip-bad", "--out", tmp_path / "b")
    assert proc.returncode == 0, proc.stderr
    lines = [json.loads(line) for line in proc.stderr.splitlines()]  # every line JSON, or this raises
    assert any(set(w) == {"warning"} and "x.log" in w["warning"] and "11" in w["warning"] for w in lines), lines
    json.loads(proc.stdout)
    plain = _fmtvproc("decode", path, "--dbc", "fmtv_j1939", "--skip-bad", "--out", tmp_path / "c")
    assert plain.returncode == 0 and any(line.startswith("warning: x.log") for line in plain.stderr.splitlines())


@pytest.mark.parametrize("length", [1, 7, 12, 32, 63, 64])
def test_signed_signals_of_any_length_read_as_twos_complement(length):
    """A 63-bit signed signal once overflowed; the expected values are Python's own integer arithmetic."""
    from types import SimpleNamespace

    from fmtvproc import j1939

    spec = SimpleNamespace(layout=SimpleNamespace(length_bits=length), is_float=False, is_signed=True, scale=0.5,
                           offset=1.0, message="m", signal="s")
    values = sorted({0, 1, (1 << (length - 1)) - 1, 1 << (length - 1), (1 << length) - 1})
    expected = [0.5 * (v - (1 << length) if v >= 1 << (length - 1) else v) + 1.0 for v in values]
    assert j1939.physical_values(np.array(values, dtype=np.uint64), spec).tolist() == expected


def _trc(path: Path, header: list[str], rows: list[str]) -> Path:
    path.write_text("\n".join([*header, *rows]) + "\n")
    return path


def test_trc_1_0_error_frames_are_counted_not_refused(tmp_path):
    """PEAK's own TRC 1.0 description marks an error frame with ERROR in the data ('4  ERROR 00 19 08 08'); such a
    line once made the whole file refused."""
    from fmtvproc.canlog.read import read_log

    rows = [f"{i + 1:6d}) {1000 + 10 * i:9d}  18FEF100  8  FF 00 10 FF FF FF FF FF" for i in range(20)]
    rows.insert(5, "     6)      1049      0008  4  ERROR 00 19 08 08")
    rows.insert(9, "    10)      1085      0100  3  RTR")
    frames, report = read_log(_trc(tmp_path / "x.trc", [";##########", ";   C:\\TraceFile.trc"], rows))
    assert len(frames) == 20 and report.error_frames == 1 and report.remote_frames == 1
    assert report.bad_lines_skipped == 0


@pytest.mark.parametrize("value, days", [("39878.6772258947;", 39878.6772258947), ("yesterday", None)])
def test_trc_start_time_with_a_trailing_semicolon_reads_and_a_bad_one_is_noted(tmp_path, value, days):
    """PEAK's 1.2 example writes '$STARTTIME=39878.6772258947;'; a value that is no number was dropped silently."""
    import datetime as dt

    from fmtvproc.canlog.read import read_log

    rows = [f"{i + 1:6d})   {1000.5 + 10 * i:11.3f}  1  Rx   18FEF100  8  FF 00 10 FF FF FF FF FF" for i in range(5)]
    path = _trc(tmp_path / "x.trc", [";$FILEVERSION=1.2", f";$STARTTIME={value}", ";   C:\\TraceFile.trc"], rows)
    frames, report = read_log(path)
    assert len(frames) == 5
    if days is None:
        assert report.start_time is None and report.notes == [
            "$STARTTIME 'yesterday' is not a number of days: the file's start time is unknown"]
    else:
        assert report.notes == []
        assert report.start_time == dt.datetime(1899, 12, 30) + dt.timedelta(days=days)


@pytest.fixture(scope="module")
def clockwise_campaign(tmp_path_factory):
    """The emulator's two coast-down days on an oval driven clockwise (a copy of the configs whose apg_oval says
    so), decoded: (the sessions, the runs)."""
    from fmtvproc.stages.coastdown import read_run

    root = tmp_path_factory.mktemp("cw")
    configs = root / "configs"
    shutil.copytree(REPO / "configs", configs)
    oval = configs / "tracks" / "apg_oval.toml"
    oval.write_text(re.sub(r'lap_direction = \{ value = "counterclockwise"', 'lap_direction = { value = "clockwise"',
                           oval.read_text()))
    env = {**__import__("os").environ, "FMTVPROC_CONFIGS": str(configs)}
    tests = ["--tests", "021709_0020", "--tests", "021809_0001"]
    for args in (["synth", root / "camp", "--seed", "11", *tests], ["decode", root / "camp", "--out", root / "b"]):
        proc = subprocess.run([sys.executable, "-m", "fmtvproc.cli.main", *map(str, args)], capture_output=True,
                              text=True, env=env)
        assert proc.returncode == 0, proc.stderr
    sessions = [read_run(f)[0] for f in sorted((root / "b" / "decoded").glob("*.parquet"))]
    runs = [read_run(f)[0] for f in sorted((root / "b" / "runs").glob("*.parquet"))]
    return sessions, runs


def test_an_oval_declared_the_wrong_way_round_is_reported(clockwise_campaign):
    """A clockwise oval taken as counterclockwise once gave a confident angle factor of -0.73 ± 0.03 (truth +1)
    without a word. Declared clockwise, the calibration is plausible and quiet; declared the wrong way, it says
    that the headings are suspect."""
    import dataclasses

    from fmtvproc.coastdown.anemometer import ANGLE_FACTOR_PLAUSIBLE, calibrate
    from fmtvproc.config import load_coastdown_settings, load_track

    sessions, runs = clockwise_campaign
    oval = load_track("apg_oval")
    assert oval.lap_direction == "counterclockwise"  # the shipped config; the campaign was made clockwise
    right = calibrate(runs, dataclasses.replace(oval, lap_direction="clockwise"), load_coastdown_settings(), sessions)
    wrong = calibrate(runs, oval, load_coastdown_settings(), sessions)
    lo, hi = ANGLE_FACTOR_PLAUSIBLE
    assert lo <= right.calibration.angle_factor <= hi
    assert not [n for n in right.notes if "lap_direction" in n], right.notes
    assert [n for n in wrong.notes if "lap_direction" in n], (wrong.calibration, wrong.notes)


def test_lap_direction_turns_the_curves_the_other_way():
    import dataclasses

    from fmtvproc.config import load_track

    ccw = load_track("apg_oval")
    cw = dataclasses.replace(ccw, lap_direction="clockwise")
    p, c = ccw.point_distance_m, ccw.curve_length_m
    mid_bc = p["B"] + c / 2
    assert ccw.heading_deg([0.0, mid_bc, p["C"] + 1.0]).tolist() == pytest.approx([0.0, 270.0, 180.0])
    assert cw.heading_deg([0.0, mid_bc, p["C"] + 1.0]).tolist() == pytest.approx([0.0, 90.0, 180.0])


def test_a_csv_table_cut_mid_row_is_one_error_naming_the_line(tmp_path):
    path = tmp_path / "t.csv"
    path.write_text("time_s,vehicle_speed_kph,fuel_flow_kgph\n0,1,2\n0.1,1,2\n0.2,1\n\n")
    with pytest.raises(InputDataError, match="the last line holds 2 of the header's 3 fields") as exc:
        artifacts.read_table(path)
    assert exc.value.line == 4


def test_bsfc_refuses_steady_rows_that_cannot_determine_the_map(tmp_path, capsys):
    """Rows at one speed and torque once 'fitted' the nine terms with a singular design (a numpy warning and a
    map of nothing)."""
    n = 2000
    t = np.arange(n) * 0.1
    noise = np.random.default_rng(1).standard_normal(n)
    table = pd.DataFrame({"time_s": t, "vehicle_speed_kph": 40.0, "engine_speed_rpm": 1500.0,
                          "engine_torque_pct": 40.0, "engine_torque_nm": 300.0, "fuel_flow_kgph": 12 + 0.01 * noise,
                          "fuel_rate_lph": 14.0})
    path = artifacts.write_table(table, tmp_path / "decoded" / "x.parquet", schema="decoded/1",
                                 config={"test": "x", "kind": "drive_cycle"})
    assert run(["bsfc", str(path), "--out", str(tmp_path / "p")]) == 1
    err = capsys.readouterr().err
    assert "span too little of the engine map for the 9 terms (rank 1" in err and "Warning" not in err


def test_a_full_disk_is_one_error_and_leaves_no_file(two_campaigns, tmp_path, monkeypatch, capsys):
    """Every write goes through a temporary file renamed into place; a disk that fills up mid-write (here
    fsync fails with ENOSPC) ends the step with one error line, exit 2, and neither the target nor a temporary
    file behind."""
    import errno

    from fmtvproc import atomic

    def full(_fd):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(atomic.os, "fsync", full)
    out = tmp_path / "p"
    assert run(["economy", str(two_campaigns["truck_b"] / "decoded" / "*.parquet"), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    # the figure is written first (make's target is the table), so it is the file the full disk stops
    assert err[-1].startswith(f"error: {out / 'fuel_economy.png'}: cannot write the file: No space left")
    assert not out.exists() or not any(out.iterdir())


def test_a_step_stopped_after_its_figures_is_redone(two_campaigns, tmp_path, monkeypatch):
    """A step killed between its figures and its tables (here the first table write is interrupted) leaves its
    tables older than the input that changed, so make and batch redo it; the tables were once written first and
    a kill before the figures left current-looking tables with stale figures."""
    import os
    import time

    from fmtvproc.stages import shifts as shifts_stage

    build = tmp_path / "b"
    shutil.copytree(two_campaigns["truck_b"] / "decoded", build / "decoded")
    assert run(["shifts"] + [str(build / "decoded" / "*.parquet")]) == 0
    table = build / "params" / "shift_schedule.parquet"
    later = time.time() + 5
    os.utime(build / "decoded" / "021709_0003.parquet", (later, later))  # the input changed

    def killed(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(shifts_stage.artifacts, "write_table", killed)
    assert run(["shifts", str(build / "decoded" / "*.parquet")]) == 130  # interrupted, as the CLI reports it
    assert table.stat().st_mtime < (build / "decoded" / "021709_0003.parquet").stat().st_mtime
    assert not [p for p in (build / "params").rglob("*") if p.name.startswith(".")]  # no temporary left


def _map_without(tmp_path: Path, *columns: str) -> Path:
    """The study truck's channel map without some channels (a truck that does not broadcast them)."""
    text = (REPO / "configs" / "channels" / "fmtv_m1078.toml").read_text()
    for column in columns:
        text = re.sub(rf"\[\[{column}\]\][^\n]*\npgn = \d+\nspn = \d+\n", "", text)
    path = tmp_path / f"without_{'_'.join(columns)}.toml"
    path.write_text(text)
    return path


@pytest.mark.parametrize("missing, stage, others", [
    (("gear_selected", "gear_current"), "economy", "shifts"),
    (("fuel_rate_lph",), "shifts", "economy (ECU fuel)"),
])
def test_a_stage_runs_without_the_channels_it_does_not_need(tmp_path, capsys, missing, stage, others):
    """Issue 21: a truck without gears on its bus (or without LFE) decodes by its channel map; decode names the
    stages that cannot use the test, and the stage that does not need the channel runs: economy without gears,
    shifts without the ECU's fuel rate."""
    folder = tmp_path / "c"
    folder.mkdir()
    for name in ("021909_0001.log.gz", "021909_0001_lapdaq.csv.gz", "weather_20090219.csv"):
        shutil.copy(SAMPLE / name, folder / name)
    cmap = _map_without(tmp_path, *missing)
    (folder / "manifest.toml").write_text(
        f'[campaign]\nname = "t"\nvehicle = "fmtv_m1078_a1r"\ndbc = "fmtv_j1939"\ntrack = "apg_oval"\n'
        f'channels = "{cmap}"\n\n[[test]]\nid = "021909_0001"\nkind = "drive_cycle"\ndate = 2009-02-19\n'
        'can_log = "021909_0001.log.gz"\nlapdaq = "021909_0001_lapdaq.csv.gz"\nweather = "weather_20090219.csv"\n'
        'cycle = "ftp72"\n')
    build = tmp_path / "b"
    capsys.readouterr()
    assert run(["decode", str(folder / "manifest.toml"), "--out", str(build)]) == 0
    err = capsys.readouterr().err
    assert all(f"no {c} in the log (not in the channel map" in err for c in missing), err
    assert others in err
    table = artifacts.read_table(build / "decoded" / "021909_0001.parquet").table
    assert not set(missing) & set(table.columns)
    assert run([stage, str(build / "decoded" / "021909_0001.parquet"), "--out", str(build / "params")]) == 0


def test_the_decode_stage_is_a_python_function(tmp_path):
    """Issue 20: the decode stage without the CLI, in a few lines (fmtvproc/stages/__init__.py shows them): the
    same table, byte for byte, as `fmtvproc decode`, its warnings given to the caller, and no import of the CLI."""
    import subprocess

    from fmtvproc.stages.decode import decode_campaign

    said: list[str] = []
    rows = decode_campaign(SAMPLE, out=tmp_path / "py", tests=["021909_0001"], warn=said.append)
    assert [r["test"] for r in rows] == ["021909_0001"] and rows[0]["samples"] > 10_000
    assert run(["decode", str(SAMPLE), "--out", str(tmp_path / "cli"), "--tests", "021909_0001"]) == 0
    name = "decoded/021909_0001.parquet"
    assert (tmp_path / "py" / name).read_bytes() == (tmp_path / "cli" / name).read_bytes()
    assert all(isinstance(w, str) for w in said)
    probe = ("import sys, fmtvproc.stages.decode; "
             "print(sorted(m for m in sys.modules if m.startswith('fmtvproc.cli')))")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True, cwd=REPO)
    assert out.stdout.strip() == "[]"
