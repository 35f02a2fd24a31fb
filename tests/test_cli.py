"""The CLI: help and version, exit status policy and the one-line error format of docs/contract.md §5."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from fmtvproc import __version__
from fmtvproc.cli.main import run


def _fmtvproc(*args, env=None):
    return subprocess.run([sys.executable, "-m", "fmtvproc.cli.main", *args], capture_output=True, text=True, env=env)


def test_help_lists_the_commands():
    proc = _fmtvproc("--help")
    assert proc.returncode == 0 and "config" in proc.stdout


def test_version(capsys):
    assert run(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"fmtvproc {__version__}"


def test_config_check_passes_on_shipped_configs(capsys):
    assert run(["--json", "config", "check"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["errors"] == [] and len(summary["ok"]) >= 10


def test_a_configs_folder_that_is_not_there_or_empty_is_an_error(tmp_path, monkeypatch):
    """FMTVPROC_CONFIGS naming no folder, or a folder without configs: one error line naming it, exit 2 (it used
    to pass silently, checking nothing)."""
    import os

    for folder in (tmp_path / "nowhere", tmp_path):
        proc = _fmtvproc("config", "check", env={**os.environ, "FMTVPROC_CONFIGS": str(folder)})
        assert proc.returncode == 2, proc.stdout
        assert proc.stderr.startswith(f"error: {folder}: ") and len(proc.stderr.strip().splitlines()) == 1
        assert "Traceback" not in proc.stderr


def test_bad_input_is_one_error_line_and_exit_2(tmp_path):
    bad = tmp_path / "v.toml"
    bad.write_text('name = "x"\n')
    proc = _fmtvproc("config", "show", "vehicles", str(bad))
    assert proc.returncode == 2
    assert proc.stderr.startswith(f"error: {bad}: key 'description': missing key (")
    assert "Traceback" not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1


def test_debug_shows_the_traceback(tmp_path):
    bad = tmp_path / "v.toml"
    bad.write_text('name = "x"\n')
    proc = _fmtvproc("--debug", "config", "show", "vehicles", str(bad))
    assert proc.returncode != 0 and "Traceback" in proc.stderr


def test_an_error_under_json_is_json_on_stderr(tmp_path):
    """Issue 23: with --json the error is one JSON object on stderr (what a script parses), stdout keeps only
    results; it used to go to stdout, mixed with the summaries."""
    bad = tmp_path / "v.toml"
    bad.write_text('name = "x"\n')
    proc = _fmtvproc("--json", "config", "show", "vehicles", str(bad))
    assert proc.returncode == 2 and proc.stdout == ""
    lines = proc.stderr.splitlines()
    assert len(lines) == 1, proc.stderr
    got = json.loads(lines[0])
    assert got["exit_code"] == 2 and got["error"].startswith(f"{bad}: key 'description': missing key (")


def test_config_check_under_json_lists_every_error_and_one_json_error(tmp_path, monkeypatch, capsys):
    """`config check` of two bad configs: both in the JSON summary on stdout, the first as the JSON error on
    stderr, no text error line beside it."""
    (tmp_path / "vehicles").mkdir()
    for name in ("a", "b"):
        (tmp_path / "vehicles" / f"{name}.toml").write_text(f'name = "{name}"\n')
    monkeypatch.setenv("FMTVPROC_CONFIGS", str(tmp_path))
    assert run(["--json", "config", "check", "vehicles"]) == 2
    out, err = capsys.readouterr()
    summary = json.loads(out)
    assert summary["ok"] == [] and len(summary["errors"]) == 2
    (line,) = err.splitlines()
    assert json.loads(line) == {"error": summary["errors"][0], "exit_code": 2}


@pytest.mark.parametrize("args, message", [
    (["coastdown", "--bogus"], "No such option: --bogus"),  # a command loaded lazily
    (["config", "show", "--bogus"], "No such option: --bogus"),  # a command of a command group
    (["config", "show"], "Missing argument 'kind'"),
    (["--bogus", "coastdown"], "No such option: --bogus"),  # among the global options, before the callback
    (["ecnomy"], "No such command 'ecnomy'"),
])
def test_a_usage_error_under_json_is_one_json_line_on_stderr(capsys, args, message):
    """Issue 23: a usage error under --json is one JSON line on stderr with the help to try, exit 2 as without
    --json, instead of typer's box; without --json typer's box stays (and nothing is JSON)."""
    assert run(["--json", *args]) == 2
    out, err = capsys.readouterr()
    assert out == ""
    (line,) = err.splitlines()
    got = json.loads(line)
    assert got["exit_code"] == 2 and got["error"].startswith(message), got
    assert got["error"].endswith(" --help')") and "Try " not in got["error"]
    assert run(args) == 2
    out, err = capsys.readouterr()
    assert out == "" and message in err and "Try 'fmtvproc" in err
    assert not err.lstrip().startswith("{")


def test_a_handled_error_under_json_leaves_stdout_empty(tmp_path):
    """The issue's case: a campaign folder without decoded runs under --json."""
    proc = _fmtvproc("--json", "--campaign", str(tmp_path / "nonexistent"), "coastdown")
    assert proc.returncode == 2 and proc.stdout == ""
    (line,) = proc.stderr.splitlines()
    assert json.loads(line)["exit_code"] == 2
    plain = _fmtvproc("--campaign", str(tmp_path / "nonexistent"), "coastdown")
    assert plain.returncode == 2 and plain.stderr == f"error: {json.loads(line)['error']}\n"


def test_a_campaign_that_is_nowhere_is_said_so(tmp_path):
    """--campaign naming no folder (nor a build folder of that name) is one error naming it, before any stage
    reads it as a campaign without tests."""
    proc = _fmtvproc("--campaign", str(tmp_path / "nonexistent"), "coastdown")
    assert proc.returncode == 2
    assert proc.stderr.startswith(f"error: campaign '{tmp_path / 'nonexistent'}': no folder") and \
        proc.stderr.count("\n") == 1
    (tmp_path / "there").mkdir()
    there = _fmtvproc("--campaign", str(tmp_path / "there"), "coastdown")  # a folder: the stage's own error
    assert there.returncode == 2 and "no folder" not in there.stderr
    # a command that reads no campaign (config) or makes one (synth) is not stopped by it
    assert _fmtvproc("--campaign", str(tmp_path / "nonexistent"), "config", "check").returncode == 0


def test_an_unknown_command_suggests_the_close_ones(capsys):
    """Typer suggests among the commands loaded, and the lazy group has loaded none: the suggestion comes from the
    listing, and only for names that are close."""
    assert run(["ecnomy"]) == 2
    assert "Did you mean 'economy'?" in capsys.readouterr().err
    assert run(["zzz"]) == 2
    err = capsys.readouterr().err
    assert "No such command 'zzz'." in err and "Did you mean" not in err


def test_usage_error_exit_2():
    proc = _fmtvproc("config", "show")
    assert proc.returncode == 2
    assert run(["no-such-command"]) == 2


def test_show_lists_assumed_values(capsys):
    assert run(["config", "show", "engines", "cat_c7", "--assumed"]) == 0
    out = capsys.readouterr().out
    assert "calibration.reference_torque_nm = 1169.0  (assumed:" in out and "wot.speed_rpm" not in out


def test_show_gives_every_value_with_its_source(capsys, study):
    """`config show` prints each value as the file holds it beside its origin (the study's figures: a test weight
    of 8402 kg, §5.2.2; the first WOT speeds of Figure 4), arrays by their first items and length, and the same
    as JSON; array-of-tables keys (``variant[2].gears``) find their value too."""
    assert run(["config", "show", "vehicles", "fmtv_m1078_a1r"]) == 0
    out = capsys.readouterr().out
    assert "linear mass of 8402 kg" in study._text()  # the figure the value must be
    assert "  mass.test_mass_kg = 8402.0  (source: study §5.2.2" in out
    assert run(["config", "show", "engines", "cat_c7"]) == 0
    wot = study.wot_table()
    first = ", ".join(str(int(row[0])) for row in wot[:6])
    assert f"wot.speed_rpm = [{first}, … ({len(wot)} values)]" in capsys.readouterr().out
    assert run(["--json", "config", "show", "variants", "study_s7"]) == 0
    values = json.loads(capsys.readouterr().out)["values"]
    assert all(v["value"] is not None for v in values.values()), [k for k, v in values.items() if v["value"] is None]
    assert values["variant[2].gears"]["origin"] == "source"


#: what a command imports only when it needs it (each costs 0.2-1.3 s of start-up on the 2-core machine)
HEAVY = ("pandas", "pyarrow", "scipy", "numba", "matplotlib", "statsmodels", "cantools", "can", "asammdf", "dask")


def _imported_after(*args: str) -> set[str]:
    """The HEAVY packages in sys.modules after ``fmtvproc ARGS`` ran in a fresh interpreter."""
    code = ("import sys\nfrom fmtvproc.cli.main import run\nrun(sys.argv[1:])\n"
            f"print('imported:', *(m for m in {HEAVY!r} if m in sys.modules))")
    proc = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    return set(proc.stdout.strip().splitlines()[-1].split()[1:])


def test_help_and_config_check_import_none_of_the_stack():
    """Issue 24: ``--help`` lists the commands without importing them (it took 3 s, 8 s on a loaded machine);
    ``config check`` needs no table, solver, fitting or plotting library (numpy for the arrays; the cycle CSVs
    are read with the standard library's csv)."""
    assert _imported_after("--help") == set()
    assert _imported_after("config", "check") == set()


def test_every_commands_help_imports_none_of_the_stack():
    """Issue 24: a command's ``--help`` is its options, read without the stage behind it (each command imports its
    ``fmtvproc.stages`` module when it runs): 0.3-0.6 s on the 2-core machine, where it was 1.3-3.2 s."""
    from fmtvproc.cli.main import COMMANDS

    code = ("import sys\nfrom fmtvproc.cli.main import COMMANDS, run\nfor name in COMMANDS:\n"
            "    before = {m for m in HEAVY if m in sys.modules}\n    try:\n        run([name, '--help'])\n"
            "    except SystemExit:\n        pass\n"
            "    print('imported:', name, *sorted({m for m in HEAVY if m in sys.modules} - before))\n")
    proc = subprocess.run([sys.executable, "-c", f"HEAVY = {HEAVY!r}\n{code}"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    lines = [ln.split()[1:] for ln in proc.stdout.splitlines() if ln.startswith("imported:")]
    assert [ln[0] for ln in lines] == list(COMMANDS)
    assert {ln[0]: ln[1:] for ln in lines if ln[1:]} == {}


def test_the_listing_is_each_commands_own_help():
    """The listing reads each command's help from its source (main.command_help); it must be the help the
    command itself shows once loaded, so the two cannot drift apart."""
    import typer

    from fmtvproc.cli import main as M

    for name, (module, attr) in M.COMMANDS.items():
        loaded = M.load_command(name)
        assert loaded.help == M.command_help(module, attr), name
        assert isinstance(loaded, typer.core.TyperGroup) == (attr == "app"), name
    assert _fmtvproc("economy", "--help").returncode == 0
    assert "No such command" in _fmtvproc("ecnomy").stderr


def test_no_flag_shows_a_value_type_in_the_help(capsys):
    """Issue 23: typer printed ``--json <bool>``, ``--fitted/--no-fitted <bool>`` as if the flags took a value;
    every command's help (and the group's) lists them without one, and still types the options that take one."""
    from fmtvproc.cli.main import COMMANDS

    for args in ([], *([name] for name in COMMANDS), ["config", "check"], ["config", "show"]):
        assert run([*args, "--help"]) == 0
        text = capsys.readouterr().out
        assert "--help" in text and "<bool>" not in text, args
    run(["gap", "--help"])
    assert "<int>" in capsys.readouterr().out  # --workers still says what it takes


def test_shell_completion_completes_commands_and_a_commands_options():
    """Issue 23: tab completion (typer's, through bash's protocol); the command is loaded for its options only."""
    import os

    def complete(words: str) -> list[str]:
        env = {**os.environ, "_FMTVPROC_COMPLETE": "complete_bash", "COMP_WORDS": words,
               "COMP_CWORD": str(len(words.split()) - 1)}
        proc = subprocess.run([sys.executable, "-c", "from fmtvproc.cli.main import console; console()"],
                              capture_output=True, text=True, env=env)
        assert proc.returncode == 0, proc.stderr
        return proc.stdout.split()

    assert complete("fmtvproc ga") == ["gap"]
    assert complete("fmtvproc config s") == ["show"]
    assert "--workers" in complete("fmtvproc gap --wo")


def test_progress_bars_count_and_lines_pass_above(tmp_path):
    """A counted step is a bar with done/total and the time left, gone when complete; a line printed meanwhile
    appears above it; nothing is drawn off a terminal (issue 23: minutes of silence on gap and variants)."""
    import io

    from rich.console import Console

    from fmtvproc.cli.output import Bars
    from fmtvproc.progress import Step, counted

    out = io.StringIO()
    bars = Bars(Console(file=out, force_terminal=True, width=100))
    seen = list(counted(iter("abcd"), 4, "screening", bars))
    assert seen == list("abcd")
    bars("accepted accessory")
    text = out.getvalue()
    assert "screening" in text and "4/4" in text and "left" in text and "accepted accessory" in text
    assert bars._live is None  # closed when its count completed
    bars(Step("runs", 1, 3))
    bars("a line while the bar is drawn")
    bars.close()
    assert "1/3" in out.getvalue() and "a line while the bar is drawn" in out.getvalue()
    calls = []
    assert list(counted([1, 2], 2, "x", None)) == [1, 2] and calls == []


def test_a_stage_off_a_terminal_prints_no_progress(capsys):
    """Under capture (a pipe, make's log, CI) no bar and no timing line reach stderr."""
    assert run(["config", "check"]) == 0
    run(["--json", "economy", "/nonexistent/*.parquet"])
    err = capsys.readouterr().err
    assert "\x1b[" not in err and " s\n" not in err.replace("error:", "")


@pytest.mark.parametrize("args, where, suggested", [
    (["simulate", "--bogus"], "fmtvproc simulate", None),  # it answered "(Possible options: --out)"
    (["simulate", "--ouy"], "fmtvproc simulate", "--out"),
    (["coastdown", "--bogus"], "fmtvproc coastdown", None),
    (["config", "show", "vehicles", "x", "--asumed"], "fmtvproc config show", "--assumed"),  # in a command group
    (["--jsno", "config", "check"], "fmtvproc", "--json"),  # the top-level group's own options
    (["--bogus", "config", "check"], "fmtvproc", None),
])
def test_an_unknown_option_suggests_only_close_ones(capsys, args, where, suggested):
    """Issue 23: an unknown option suggests the options whose names are close to it, or none; the line saying
    where the help is stays."""
    assert run(args) == 2
    err = capsys.readouterr().err
    unknown = next(a for a in args if a.startswith("--"))
    assert f"No such option: {unknown}" in err and f"Try '{where} --help' for help." in err, err
    if suggested is None:
        assert "Possible options" not in err, err
    else:
        assert f"No such option: {unknown} (Possible options: {suggested})" in err, err


def test_close_options_compares_the_names_without_their_dashes():
    """The cause of "--bogus: Possible options: --out": the shared ``--`` makes difflib find them 0.67 alike."""
    from difflib import get_close_matches

    from fmtvproc.cli.flags import close_options

    assert get_close_matches("--bogus", ["--out", "--help"]) == ["--out"]
    assert close_options("--bogus", ["--out", "--help"]) == []
    assert close_options("--ouy", ["--out", "--help"]) == ["--out"]
    assert close_options("--figure", ["--figures", "--no-figures", "-f"]) == ["--figures", "--no-figures"]
