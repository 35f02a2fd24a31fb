"""``fmtvproc synth``: write a synthetic proving-ground campaign with a known truth."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from fmtvproc.cli.output import emit
from fmtvproc.errors import UsageError


def _effects(pairs: list[str] | None) -> dict:
    out = {}
    for pair in pairs or []:
        if "=" not in pair:
            raise UsageError(f"--effect '{pair}' is not NAME=VALUE", hint="e.g. --effect accessory_kw=5")
        key, value = pair.split("=", 1)
        try:
            out[key.strip()] = float(value)
        except ValueError as exc:
            raise UsageError(f"--effect {key}: '{value}' is not a number") from exc
    return out


def synth(
    out_dir: Annotated[Path, typer.Argument(help="folder to write the campaign into")],
    seed: Annotated[int, typer.Option("--seed", help="seed of the truth and of all noise")] = 2009,
    effect: Annotated[list[str] | None, typer.Option("--effect", help="truth field NAME=VALUE (repeatable)")] = None,
    tests: Annotated[list[str] | None, typer.Option("--tests", help="only these test ids (repeatable)")] = None,
    summary_only: Annotated[bool, typer.Option("--summary", help="only compute and print the summary")] = False,
):
    """Emulate the proving ground (truth truck, sensors, CAN bus, logger) and write a raw campaign in the
    docs/contract.md §2 formats with its truth.toml (for tests only)."""
    from fmtvproc.synth.campaign import build_campaign, campaign_summary
    from fmtvproc.synth.write import write_campaign

    overrides = _effects(effect)
    if not summary_only and out_dir.exists() and (not out_dir.is_dir() or any(out_dir.iterdir())):
        raise UsageError("exists and is not an empty folder", path=out_dir,
                         hint="give a new or empty folder (synth never overwrites a campaign)")
    try:
        truth, recordings = build_campaign(seed, overrides, tests)
    except KeyError as exc:
        raise UsageError(f"--effect: unknown truth field {exc}", hint="see truth.toml for the field names") from exc
    if not recordings:
        raise UsageError("no test selected", hint="check the --tests ids")
    if summary_only:
        summary = campaign_summary(truth, recordings)
        lines = [f"campaign of {len(recordings)} tests (seed {seed}), not written"]
    else:
        summary = write_campaign(out_dir, truth, recordings, seed=seed, rng_seed=seed + 2)
        lines = [f"wrote {len(recordings)} tests to {out_dir}"]
    if "mpg_mean" in summary:
        lines.append(f"fuel economy: mean {summary['mpg_mean']:.2f} mi/gal (min {summary['mpg_min']:.2f}, max "
                     f"{summary['mpg_max']:.2f}, COV {summary['mpg_cov_pct']:.2f} %) over "
                     f"{len(summary['mpg'])} FTP-72 tests")
    for test_id, times in summary["coastdown_90_20_s"].items():
        shown = ", ".join("-" if t is None else f"{t:.1f}" for t in times)
        lines.append(f"coast-down {test_id}: 90->20 km/h [s] {shown}")
    lines.append("shift speeds up " + ", ".join(f"{k} {v:.2f}" for k, v in summary["shift_up_kph"].items())
                 + "; down " + ", ".join(f"{k} {v:.2f}" for k, v in summary["shift_down_kph"].items()))
    emit(summary, lines)
