"""The CLI: help and version, exit status policy and the one-line error format of DESIGN.md §5."""

from __future__ import annotations

import json
import subprocess
import sys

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


def test_usage_error_exit_2():
    proc = _fmtvproc("config", "show")
    assert proc.returncode == 2
    assert run(["no-such-command"]) == 2


def test_show_lists_assumed_values(capsys):
    assert run(["config", "show", "engines", "cat_c7", "--assumed"]) == 0
    out = capsys.readouterr().out
    assert "calibration.reference_torque_nm: assumed:" in out and "wot.speed_rpm" not in out
