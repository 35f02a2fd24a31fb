"""Where a campaign's raw data and build artifacts live (docs/contract.md §1, §5).

A campaign is a folder of raw data with a manifest.toml; by name it is ``sample_logs/<name>``. Its artifacts go
to ``build/<name>/``. With no ``--campaign`` the ``FMTVPROC_CAMPAIGN`` environment variable, and then the shipped
sample campaign, are used.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

#: the shipped sample campaign (sample_logs/<name>)
DEFAULT_CAMPAIGN = "fmtv_m1078_2009"
STAGE_FOLDERS = ("decoded", "runs", "params", "sim", "gap", "report")


@dataclass(frozen=True)
class CampaignPaths:
    name: str
    raw_dir: Path
    build_dir: Path

    @property
    def manifest(self) -> Path:
        return self.raw_dir / "manifest.toml"

    def stage_dir(self, stage: str) -> Path:
        if stage not in STAGE_FOLDERS:
            raise ValueError(f"unknown stage folder {stage!r}")
        return self.build_dir / stage


def campaign_paths(ref: str | os.PathLike | None = None, *, root: Path | None = None) -> CampaignPaths:
    """Paths of a campaign given by name or folder (``None``: $FMTVPROC_CAMPAIGN, then the sample campaign)."""
    root = Path.cwd() if root is None else root
    ref = ref if ref is not None else os.environ.get("FMTVPROC_CAMPAIGN") or DEFAULT_CAMPAIGN
    given = Path(ref)
    raw = given if given.is_dir() or len(given.parts) > 1 else root / "sample_logs" / given
    name = raw.name
    return CampaignPaths(name=name, raw_dir=raw, build_dir=root / "build" / name)
