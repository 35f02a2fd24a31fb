"""Shared fixtures: the study text (for independent expected values) and the docs/contract.md artifact checker."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import study_text

# before numpy loads: fmtvproc sets one BLAS thread (fmtvproc/__init__.py), as every fmtvproc command has it. A
# test module that imported numpy first left the suite on OpenBLAS's own threads, whose locks and spinning
# made the gap's searches on 2 threads or processes 1.6-2.3 times slower (docs/speed.md)
import fmtvproc  # noqa: F401

REPO = Path(__file__).resolve().parents[1]


#: the real CANedge recordings and their DBC, copied into the project with their licence (tests/data/can/README.md)
CAN_DATA = Path(__file__).resolve().parent / "data" / "can"


def shared_dir() -> Path:
    env = os.environ.get("FMTVPROC_SHARED")
    return Path(env) if env else REPO.parent / "shared"


@pytest.fixture
def study():
    """The study-table parser; tests that compare with the study need shared/reference beside the repo."""
    if study_text.study_path() is None:
        pytest.skip("shared/reference/fmtv_amt_fuel_economy_study.txt not found (set FMTVPROC_SHARED)")
    return study_text


@pytest.fixture
def check_artifact():
    """Run shared/tools/check_artifact.py on files; returns (exit status, output)."""
    tool = shared_dir() / "tools" / "check_artifact.py"
    if not tool.is_file():
        pytest.skip(f"{tool} not found (set FMTVPROC_SHARED)")

    def run(*paths):
        proc = subprocess.run([sys.executable, str(tool), *map(str, paths)], capture_output=True, text=True)
        return proc.returncode, proc.stdout + proc.stderr

    return run


@pytest.fixture(scope="session")
def show(pytestconfig):
    """Print to the terminal even while pytest captures the output: the acceptance tables (confusion matrix,
    calibration errors over seeds) that the issues ask to see in the test output."""
    capture = pytestconfig.pluginmanager.getplugin("capturemanager")

    def out(text: str) -> None:
        with capture.global_and_fixture_disabled():
            sys.stdout.write(text + "\n")
            sys.stdout.flush()

    return out


# CI runs the property tests with a fixed example sequence (reproducible); locally they explore anew each run
from hypothesis import settings  # noqa: E402

settings.register_profile("ci", derandomize=True, deadline=None)
if os.environ.get("CI"):
    settings.load_profile("ci")


@pytest.fixture(scope="session")
def sample_params(tmp_path_factory):
    """The shipped sample campaign decoded and through the parameter stages (coastdown, bsfc, shifts, converter)
    once per session: (build folder with decoded/ and runs/, params folder)."""
    from fmtvproc.cli.main import run

    sample = REPO / "sample_logs" / "fmtv_m1078_2009"
    out = tmp_path_factory.mktemp("sample_campaign")
    params = out / "params"
    assert run(["decode", str(sample / "manifest.toml"), "--out", str(out)]) == 0
    decoded = sorted(str(f) for f in (out / "decoded").glob("*.parquet"))
    assert run(["coastdown", *sorted(str(f) for f in (out / "runs").glob("*.parquet")), "--out", str(params),
                "--no-figures"]) == 0
    assert run(["bsfc", *decoded, "--out", str(params)]) == 0
    assert run(["shifts", *decoded, "--out", str(params)]) == 0
    assert run(["converter", *decoded, "--roadload", str(params / "roadload.parquet"), "--out", str(params)]) == 0
    return out, params
