"""The campaign pipeline's graph (fmtvproc/pipeline.py), make on it (pipelines/campaign.mk), fmtvproc batch on
dask, and the cross-campaign query of the README.

The dependency tests run real GNU make on the real rules with a stand-in for fmtvproc that only touches each
step's outputs (and logs the step), so what is rerun after touching a file is make's answer on our rules, in
seconds. The end-to-end test runs the real pipeline twice, by make and by a 2-worker dask LocalCluster, on the
shipped sample campaign, and compares every artifact byte for byte (docs/contract.md §1: same inputs, same bytes).
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from fmtvproc import pipeline
from fmtvproc.cli.main import run
from fmtvproc.decode.manifest import load_manifest
from fmtvproc.errors import UsageError
from fmtvproc.paths import campaign_paths

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "sample_logs" / "fmtv_m1078_2009"
FMTVPROC = Path(sys.executable).parent / "fmtvproc"
MAKE = shutil.which("make")
CAMPAIGN_MK = REPO / "pipelines" / "campaign.mk"
needs_make = pytest.mark.skipif(MAKE is None, reason="GNU make not installed")


def _copy_campaign(dest: Path, name: str = "camp", tests: list[str] | None = None) -> Path:
    """A copy of the sample campaign named ``name`` (its own files, so touching them leaves the repo alone),
    optionally with only some of its tests in the manifest."""
    folder = dest / name
    shutil.copytree(SAMPLE, folder)
    manifest = folder / "manifest.toml"  # a campaign of its own: its manifest names it (the campaign column)
    manifest.write_text(manifest.read_text().replace('name = "fmtv_m1078_2009"', f'name = "{name}"', 1))
    if tests is not None:
        text = (folder / "manifest.toml").read_text()
        head, *blocks = text.split("[[test]]")
        keep = [b for b in blocks if re.search(r'id\s*=\s*"([^"]+)"', b)[1] in tests]
        (folder / "manifest.toml").write_text(head + "".join("[[test]]" + b for b in keep))
    return folder


def _plan(folder: Path, root: Path) -> pipeline.Plan:
    paths = campaign_paths(str(folder), root=root)
    return pipeline.plan(load_manifest(paths.manifest), str(folder), paths, root=root)


def test_the_sample_campaigns_graph(tmp_path):
    """Each stage reads exactly the tests of its kind (the manifest's kinds); every step comes after what it
    needs; the report comes last and reads everything."""
    manifest = load_manifest(SAMPLE / "manifest.toml")
    plan = _plan(SAMPLE, REPO)
    kinds = {t.id: t.kind for t in manifest.tests}
    decoded = {k: {f"build/fmtv_m1078_2009/decoded/{t}.parquet" for t, kk in kinds.items() if kk == k}
               for k in ("coastdown", "drive_cycle")}
    names = [s.name for s in plan.steps]
    assert names[:len(kinds)] == [f"decode/{t.id}" for t in manifest.tests]
    assert len(set(names)) == len(names)
    for step in plan.steps:  # an order that runs each step after the steps it needs
        assert all(names.index(a) < names.index(step.name) for a in step.after)
    ins = {s.name: {i for i in s.inputs if "/decoded/" in i} for s in plan.steps}
    assert ins["coastdown"] == decoded["coastdown"]
    for stage in ("bsfc", "shifts", "economy", "gap"):
        assert ins[stage] == decoded["drive_cycle"], stage
    assert not ins["variants"] and not ins["simulate/fmtv_allison_baseline"]
    assert set(plan.step("report").after) == set(names) - {"report"}
    test = manifest.tests[0]
    assert plan.step(f"decode/{test.id}").args == ("--campaign", str(SAMPLE), "decode", "--csv", "--tests", test.id)
    assert f"sample_logs/fmtv_m1078_2009/{test.can_log.name}" in plan.step(f"decode/{test.id}").inputs


def test_a_campaign_without_coast_downs_has_no_road_load_chain(tmp_path):
    """No coast-down test: no coastdown step, and no gap or variants, which need the fitted road load."""
    folder = _copy_campaign(tmp_path, tests=["021709_0005", "021709_0009"])
    names = [s.name for s in _plan(folder, tmp_path).steps]
    assert "coastdown" not in names and "gap" not in names and "variants" not in names
    assert {"decode/021709_0005", "decode/021709_0009", "bsfc", "shifts", "economy", "report"} <= set(names)


def test_make_cannot_carry_a_path_with_a_space(tmp_path, capsys):
    folder = _copy_campaign(tmp_path, name="my campaign", tests=["021709_0005"])
    with pytest.raises(UsageError, match="make cannot track"):
        pipeline.makefile(_plan(folder, tmp_path))
    os.chdir(tmp_path)
    assert run(["batch", str(folder), "--makefile", str(tmp_path / "p.mk")]) == 2
    assert "make cannot track the path" in capsys.readouterr().err
    assert not (tmp_path / "p.mk").exists()


def test_batch_refuses_an_unknown_stage_and_a_missing_campaign(tmp_path, capsys):
    os.chdir(tmp_path)
    assert run(["batch", str(SAMPLE), "--stage", "bogus"]) == 2
    assert "unknown stage 'bogus'" in capsys.readouterr().err
    assert run(["batch", str(tmp_path / "nowhere"), "--makefile", "x.mk"]) == 2
    assert "no manifest.toml" in capsys.readouterr().err


_STAND_IN = '''#!{python}
"""Stand-in for fmtvproc under make: 'batch' is the real command; any other step touches its outputs."""
import subprocess, sys
from pathlib import Path
args = sys.argv[1:]
if "batch" in args:
    sys.exit(subprocess.call([{real!r}, *args]))
from fmtvproc import pipeline
from fmtvproc.decode.manifest import load_manifest
from fmtvproc.paths import campaign_paths
paths = campaign_paths(args[1])
plan = pipeline.plan(load_manifest(paths.manifest), args[1], paths)
step = next(s for s in plan.steps if s.args == tuple(args))
for out in step.outputs:
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    Path(out).touch()
with open({log!r}, "a") as fh:
    fh.write(step.name + "\\n")
'''


@needs_make
def test_make_reruns_exactly_what_depends_on_a_touched_file(tmp_path):
    """Real make on the real rules: a first make runs every step, a second runs none, touching one recording
    reruns its decode and the stages that read it, touching a config reruns what reads configs, not decode."""
    configs = tmp_path / "configs"
    shutil.copytree(REPO / "configs", configs)
    folder = _copy_campaign(tmp_path)
    log = tmp_path / "steps.log"
    stand_in = tmp_path / "fmtvproc-stand-in"
    stand_in.write_text(_STAND_IN.format(python=sys.executable, real=str(FMTVPROC), log=str(log)))
    stand_in.chmod(0o755)
    env = {**os.environ, "FMTVPROC_CONFIGS": str(configs)}

    def make(*extra) -> list[str]:
        log.write_text("")
        proc = subprocess.run([MAKE, "-f", str(CAMPAIGN_MK), f"CAMPAIGN={folder}", f"FMTVPROC={stand_in}", *extra],
                              cwd=tmp_path, env=env, capture_output=True, text=True)
        assert proc.returncode == 0, proc.stdout + proc.stderr
        return sorted(log.read_text().split())

    def touch(path: Path) -> None:
        time.sleep(0.02)  # past the outputs' modification times
        path.touch()

    every = sorted(s.name for s in _plan(folder, tmp_path).steps)
    assert make() == every
    assert make() == []
    question = subprocess.run([MAKE, "-q", "-f", str(CAMPAIGN_MK), f"CAMPAIGN={folder}", f"FMTVPROC={stand_in}"],
                              cwd=tmp_path, env=env)
    assert question.returncode == 0  # make -q: everything is up to date
    touch(folder / "021709_0005_lapdaq.csv.gz")  # a drive-cycle test
    assert make() == ["bsfc", "converter", "decode/021709_0005", "economy", "gap", "report", "shifts", "variants"]
    touch(folder / "021809_0001.log.gz")  # a coast-down test
    # a coast-down's neutral idle is the accessories' load the converter stage takes off the pump
    assert make() == ["coastdown", "converter", "decode/021809_0001", "gap", "report", "variants"]
    touch(folder / "weather_20090219.csv")  # the weather of four drive-cycle tests
    assert make() == ["bsfc", "converter", "decode/021909_0001", "decode/021909_0003", "decode/021909_0004",
                      "decode/021909_0006", "economy", "gap", "report", "shifts", "variants"]
    touch(configs / "fuels" / "df2.toml")  # any config may matter to a parameter stage, none to decode
    assert make() == sorted(n for n in every if not n.startswith("decode/"))
    assert make("coastdown") == []
    (tmp_path / "build" / "camp" / "params" / "roadload.parquet").unlink()  # a lost artifact is remade
    assert make() == ["coastdown", "converter", "gap", "report", "variants"]


def _files(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file() and p.name != "pipeline.mk"}


@needs_make
def test_make_and_batch_give_the_same_bytes(tmp_path):
    """The whole pipeline on the shipped campaign by make and by fmtvproc batch on a 2-worker LocalCluster, in two
    working folders: every file under build/<campaign>/ (tables, figures, report, configs written by gap) is
    the same bytes. Then a second make (and a second batch) does nothing. What make reruns after a touched file
    is test_make_reruns_exactly_what_depends_on_a_touched_file's (the real rules, a stand-in for the steps), and
    that a stage run again over a built folder gives make's bytes is test_readme's (every stage's command after
    make all): a third whole pipeline here would check neither more, at a third of this test's time."""
    pytest.importorskip("dask.distributed")
    by_make, by_batch = tmp_path / "make", tmp_path / "batch"
    by_make.mkdir()
    by_batch.mkdir()
    folder = _copy_campaign(tmp_path)
    cmd = [MAKE, "-j2", "-f", str(CAMPAIGN_MK), f"CAMPAIGN={folder}", f"FMTVPROC={FMTVPROC}"]
    proc = subprocess.run(cmd, cwd=by_make, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    proc = subprocess.run([str(FMTVPROC), "--json", "batch", str(folder), "--workers", "2"], cwd=by_batch,
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    a, b = _files(by_make / "build" / "camp"), _files(by_batch / "build" / "camp")
    assert (by_make / "build" / "camp" / "report" / "index.html").is_file()
    assert sorted(a) == sorted(b)
    assert [f for f in a if a[f] != b[f]] == []
    assert subprocess.run([*cmd, "-q"], cwd=by_make).returncode == 0  # a second make all does nothing
    again = subprocess.run([str(FMTVPROC), "--json", "batch", str(folder)], cwd=by_batch, capture_output=True,
                           text=True)
    assert again.returncode == 0 and '"up to date"' in again.stdout and '"done"' not in again.stdout


def test_the_readme_query_runs_across_campaigns(tmp_path):
    """The README's DuckDB query over build/*/decoded/*.parquet and build/*/params/fuel_economy.parquet, on two
    campaigns: campaign and test come out as columns, one row per test."""
    duckdb = pytest.importorskip("duckdb")
    readme = (REPO / "README.md").read_text()
    queries = re.findall(r"```sql\n(.*?)```", readme, flags=re.S)
    assert len(queries) >= 2
    os.chdir(tmp_path)
    for name in ("season_a", "season_b"):
        folder = _copy_campaign(tmp_path, name=name, tests=["021709_0005", "021709_0009"])
        assert run(["--campaign", str(folder), "decode"]) == 0
        assert run(["--campaign", str(folder), "economy"]) == 0
    con = duckdb.connect()
    decoded = con.execute(queries[0]).df()
    assert sorted(zip(decoded.campaign, decoded.test, strict=True)) == [
        ("season_a", "021709_0005"), ("season_a", "021709_0009"), ("season_b", "021709_0005"),
        ("season_b", "021709_0009")]
    assert (decoded.duration_s > 1000).all()  # FTP-72 is 1369 s long (configs/cycles/ftp72.csv)
    economy = con.execute(queries[1]).df()
    assert set(economy.campaign) == {"season_a", "season_b"} and len(economy) == 4
    assert economy.fuel_economy_mpg.between(3, 15).all()


def test_batch_without_dask_says_how_to_install(monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(sys.modules, "dask", None)  # import dask.distributed now raises ImportError
    monkeypatch.setitem(sys.modules, "dask.distributed", None)
    os.chdir(tmp_path)
    assert run(["batch", str(SAMPLE), "--stage", "economy"]) == 2
    assert "pip install 'fmtvproc[dask]'" in capsys.readouterr().err


def test_batch_reports_a_failed_step_and_skips_what_needs_it(tmp_path):
    """A garbled recording: its decode fails with the decoder's own message, the stages that need it are not run,
    the other test's decode is done, and batch exits with the failed step's status (2, bad input)."""
    pytest.importorskip("dask.distributed")
    folder = _copy_campaign(tmp_path, tests=["021709_0005", "021709_0009"])
    (folder / "021709_0009.log.gz").write_bytes(b"not a gzip file at all")
    proc = subprocess.run([str(FMTVPROC), "--json", "batch", str(folder), "--stage", "economy"], cwd=tmp_path,
                          capture_output=True, text=True)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    steps = {s["step"]: s for s in json.loads(proc.stdout)["steps"]}
    assert steps["decode/021709_0005"]["status"] == "done"
    assert steps["decode/021709_0009"]["status"] == "failed"
    assert "021709_0009.log.gz" in steps["decode/021709_0009"]["message"]
    assert steps["economy"]["status"] == "not run"
    failed = json.loads(proc.stderr.splitlines()[-1])  # under --json the error is JSON on stderr (issue 23)
    assert failed["exit_code"] == 2 and failed["error"].startswith("1 step(s) failed, first camp decode/021709_0009")
    assert not (tmp_path / "build" / "camp" / "params" / "fuel_economy.parquet").exists()


def test_a_batch_step_calls_its_stage_in_process_printing_nothing(tmp_path, capfd):
    """Issue 20: ``fmtvproc batch`` runs a step by calling its stage's ``run`` (no command, no redirected output):
    nothing reaches stdout or stderr, the warnings are kept with the outcome, a bad input is the stage's error
    line with its exit status, and the artifacts are those of the step's command (``make all``'s)."""
    from fmtvproc import batch as B

    folder = _copy_campaign(tmp_path, tests=["021709_0005", "021709_0009"])
    root = tmp_path / "by_batch"
    root.mkdir()
    plan = _plan(folder, root)
    outcomes = {}
    for name in ("decode/021709_0005", "decode/021709_0009", "economy"):
        step = plan.step(name)
        outcomes[name] = B.run_step(str(root), {}, plan.campaign, plan.ref, step, False,
                                    *(outcomes[a] for a in step.after))
    assert capfd.readouterr() == ("", "")
    assert all(o.status == B.DONE for o in outcomes.values()), outcomes
    by_make = tmp_path / "by_make"
    by_make.mkdir()
    os.chdir(by_make)
    for name in ("decode/021709_0005", "decode/021709_0009", "economy"):
        assert run(list(plan.step(name).args)) == 0
    for rel in plan.step("economy").outputs + plan.step("decode/021709_0005").outputs:
        assert (root / rel).read_bytes() == (by_make / rel).read_bytes(), rel
    capfd.readouterr()  # what the commands printed
    (folder / "021709_0009.log.gz").write_bytes(b"not a gzip file at all")
    bad = B.run_step(str(root), {}, plan.campaign, plan.ref, plan.step("decode/021709_0009"), True)
    assert capfd.readouterr() == ("", "")
    assert (bad.status, bad.exit_code) == (B.FAILED, 2) and bad.message.startswith("error: ") \
        and "021709_0009.log.gz" in bad.message
