"""The README run as a new user runs it (issue 19): `make all`, then every command of its "Commands" block in
order, leaves what `make all` wrote byte for byte as it was. Slow (a whole pipeline and every command, about ten
minutes on 2 cores), so behind FMTVPROC_SLOW; CI runs it."""

from __future__ import annotations

import hashlib
import os
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
FMTVPROC = Path(sys.executable).parent / "fmtvproc"
MAKE = shutil.which("make")
BUILD = "build/fmtv_m1078_2009"


def readme_commands(text: str) -> list[str]:
    """The fmtvproc commands of the README's "## Commands" block, in order, comments dropped."""
    block = text.split("## Commands", 1)[1].split("```sh", 1)[1].split("```", 1)[0]
    out = []
    for line in block.splitlines():
        words = shlex.split(line, comments=True)
        if words and words[0] == ".venv/bin/fmtvproc":
            out.append(line.split(" #", 1)[0].strip())
    return out


def _copy_repo(work: Path, *paths: str) -> Path:
    """The repository's sources as git has them (``paths`` only, when given) in ``work``, no build, with this
    environment's fmtvproc as ``.venv/bin/fmtvproc``."""
    files = subprocess.run(["git", "ls-files", *paths], cwd=REPO, capture_output=True, text=True,
                           check=True).stdout.split()
    for f in files:
        if (REPO / f).is_file():
            (work / f).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(REPO / f, work / f)
    (work / ".venv" / "bin").mkdir(parents=True)
    (work / ".venv" / "bin" / "fmtvproc").symlink_to(FMTVPROC)
    return work


def _digests(root: Path) -> dict[str, str]:
    return {p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def test_the_commands_block_is_found():
    cmds = readme_commands((REPO / "README.md").read_text())
    assert len(cmds) >= 20 and cmds[0] == ".venv/bin/fmtvproc --help"
    assert any(c.startswith(".venv/bin/fmtvproc gap") for c in cmds)


@pytest.mark.slow
@pytest.mark.skipif(not os.environ.get("FMTVPROC_SLOW"), reason="the README in order: set FMTVPROC_SLOW=1")
@pytest.mark.skipif(MAKE is None, reason="GNU make not installed")
def test_the_readme_in_order_keeps_make_alls_results(tmp_path):
    """A copy of the repository's sources (git's files, no build), `make all` there with this environment's
    fmtvproc, every README command in order (their /tmp outputs moved into the test's folder), then: no command
    failed, every file make all wrote has the same bytes (the report too, once the files the README's
    optimize-shifts added beside the pipeline's are gone; its simulate of another model writes outside the
    campaign's folder), and the README's aside outputs exist."""
    work = _copy_repo(tmp_path / "repo")
    env = {**os.environ, "FMTVPROC_CONFIGS": str(work / "configs")}
    make = [MAKE, "-f", "pipelines/campaign.mk", f"FMTVPROC={FMTVPROC}", "-j2"]
    first = subprocess.run(make, cwd=work, capture_output=True, text=True, env=env)
    assert first.returncode == 0, first.stderr[-3000:]
    made = _digests(work / BUILD)
    aside = tmp_path / "aside"
    aside.mkdir()
    failed = []
    for cmd in readme_commands((work / "README.md").read_text()):
        line = cmd.replace("/tmp/", f"{aside}/")
        proc = subprocess.run(line, shell=True, cwd=work, capture_output=True, text=True, env=env)
        if proc.returncode != 0:
            failed.append(f"{cmd}: exit {proc.returncode}: {proc.stderr.strip().splitlines()[-1:]}")
    assert not failed, "\n".join(failed)
    after = _digests(work / BUILD)
    changed = sorted(k for k in made if after.get(k) != made[k] and not k.startswith("report/"))
    assert not changed, f"the README's commands changed what make all wrote: {changed}"
    # the report describes the whole build folder, so it also lists what the README's optimize-shifts added
    # beside the pipeline's files; without those files it is make all's report again
    added = sorted(k for k in after if k not in made)
    assert added and all(k.startswith("sim/") for k in added), added
    assert (work / "build" / "files" / "sim" / "fmtv_eaton_base_fd_us06_kinematic.parquet").is_file()
    assert not any(k.endswith("_kinematic.parquet") for k in added), added
    for k in added:
        (work / BUILD / k).unlink()
    proc = subprocess.run([str(FMTVPROC), "report"], cwd=work, capture_output=True, text=True, env=env)
    assert proc.returncode == 0, proc.stderr
    again = _digests(work / BUILD)
    assert {k: again[k] for k in made if k.startswith("report/")} == \
        {k: made[k] for k in made if k.startswith("report/")}
    for out in re.findall(r"--out /tmp/(\S+)", (work / "README.md").read_text()):
        assert (aside / out).exists(), out


def readme_block(text: str, heading: str) -> str:
    """The first ```sh block under a README heading, as it is (continuation lines and comments kept)."""
    return text.split(heading, 1)[1].split("```sh", 1)[1].split("```", 1)[0]


@pytest.mark.slow
@pytest.mark.skipif(not os.environ.get("FMTVPROC_SLOW"), reason="the README's own truck: set FMTVPROC_SLOW=1")
@pytest.mark.skipif(MAKE is None, reason="GNU make not installed")
def test_your_own_truck_as_the_readme_says(tmp_path):
    """The README's "Your own truck and DBC" block run as written (its /tmp/ paths moved into the test's folder;
    `make all` is the campaign make file with this environment's fmtvproc, as make all runs it after its set-up):
    a new vehicle, engine, gearbox, schedule, model and DBC under FMTVPROC_CONFIGS, a campaign that names them,
    the whole pipeline. Checked: every command succeeds; the decoded tables name the new vehicle and DBC; the gap
    ran the new model; and it names the mass the config overstates, its interval covering the difference between
    the config's 8902 kg and the synthetic truck's mass from its truth.toml (written by the emulator, not by the
    gap), issue 23."""
    import tomllib

    from fmtvproc import artifacts

    work = _copy_repo(tmp_path / "repo", "configs", "pipelines", "fmtvproc")
    block = readme_block((REPO / "README.md").read_text(), "## Your own truck and DBC")
    aside = tmp_path / "aside"
    aside.mkdir()
    script = (f'make() {{ if [ "$1" = all ]; then shift; command make -f pipelines/campaign.mk '
              f'FMTVPROC={FMTVPROC} -j2 "$@"; else command make "$@"; fi; }}\n'
              + block.replace("/tmp/", f"{aside}/"))
    env = {k: v for k, v in os.environ.items() if k != "FMTVPROC_CONFIGS"}
    proc = subprocess.run(["bash", "-e", "-c", script], cwd=work, capture_output=True, text=True, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    build = work / "build" / "my_campaign"
    decoded = artifacts.read_table(build / "decoded" / "021709_0003.parquet")
    assert decoded.config["vehicle"] == "my_truck" and decoded.config["dbc"] == "my_truck"
    gap = artifacts.read_table(build / "gap" / "accepted.parquet")
    assert artifacts.read_table(build / "gap" / "gap_per_test.parquet").config["model"] == "my_truck_model"
    truth = tomllib.loads((aside / "my_campaign" / "truth.toml").read_text())["truth"]
    found = {a["effect"]: a for a in gap.meta["accepted"]}
    lo, hi = found["payload"]["interval"]["mass_kg"]
    assert lo <= truth["test_mass_kg"] - 8902.0 <= hi, (lo, hi, truth["test_mass_kg"])
    assert (build / "report" / "index.html").is_file()
