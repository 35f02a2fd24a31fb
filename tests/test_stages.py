"""The stages from Python (issue 20): the block of docs/contract.md §8 runs as written there and gives the
commands' artifacts byte for byte. Expected values: the commands' own files on the same decoded tables (the
session's ``sample_params``, made through the CLI), so the check is that the two ways are one computation."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from fmtvproc.cli.main import run

REPO = Path(__file__).resolve().parents[1]


def _snippet() -> str:
    text = (REPO / "docs" / "contract.md").read_text(encoding="utf-8")
    section = text[text.index("## 8. The stages from Python"):]
    return re.search(r"```python\n(.*?)```", section, re.S)[1]


def test_the_contracts_python_block_gives_the_commands_bytes(sample_params, tmp_path, capsys, check_artifact):
    build, params = sample_params
    code = _snippet()
    assert 'Path("build/fmtv_m1078_2009")' in code and 'Path("build/py")' in code  # what this test replaces
    out = tmp_path / "py"
    code = code.replace('Path("build/fmtv_m1078_2009")', repr(build).replace("PosixPath", "Path")) \
        .replace('Path("build/py")', repr(out).replace("PosixPath", "Path"))
    namespace: dict = {}
    exec(compile(code, "docs/contract.md §8", "exec"), namespace)  # noqa: S102 - the docs' own block
    printed = capsys.readouterr().out.splitlines()[-1].split()
    assert float(printed[0]) == pytest.approx(namespace["road"].road_load["f0_n"])
    assert Path(printed[-1]) == out / "report" / "index.html" and Path(printed[-1]).is_file()
    # the parameter stages: the commands wrote these into `params` from the same tables
    same = ["roadload_runs", "roadload", "anemometer", "coastdown_check", "bsfc_fit", "bsfc_map", "shift_schedule",
            "shift_events", "converter", "driveline"]
    for name in same:
        assert (out / "params" / f"{name}.parquet").read_bytes() == (params / f"{name}.parquet").read_bytes(), name
    for figure in ("bsfc_map.png", "bsfc_residuals.png", "figures/shift_schedule.png", "figures/converter.png"):
        assert (out / "params" / figure).read_bytes() == (params / figure).read_bytes(), figure
    # economy and simulate are not in the session's parameters: their commands, here
    decoded = sorted(str(f) for f in (build / "decoded").glob("*.parquet"))
    assert run(["economy", *decoded, "--out", str(tmp_path / "cli")]) == 0
    assert run(["simulate", "--model", "fmtv_allison_baseline", "--cycle", "ftp72", "--out",
                str(tmp_path / "cli" / "baseline_ftp72.parquet")]) == 0
    assert (out / "params" / "fuel_economy.parquet").read_bytes() == \
        (tmp_path / "cli" / "fuel_economy.parquet").read_bytes()
    assert (out / "sim" / "baseline_ftp72.parquet").read_bytes() == \
        (tmp_path / "cli" / "baseline_ftp72.parquet").read_bytes()
    rc, text = check_artifact(*(out / "params").glob("*.parquet"), out / "sim" / "baseline_ftp72.parquet")
    assert rc == 0, text
    # the report of that folder shows what the block made, and says that the gap and the variants did not run
    status = {s.key: s.status for s in namespace["page"].report.sections}
    assert {k: status[k] for k in ("fuel_economy", "shifts", "converter")} == dict.fromkeys(
        ("fuel_economy", "shifts", "converter"), "present")
    assert status["gap"] == "not run"
