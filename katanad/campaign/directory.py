"""Where a campaign is kept: its directory's name, and the checks before anything moves."""

from __future__ import annotations

import shutil
import time
from pathlib import Path

import yaml

from katanad.errors import InputError
from katanad.interchange.yaml_input import read_yaml
from katanad.plan import Plan, validate

_MIN_FREE_BYTES = 50 * 2**20


def campaign_directory(base: Path, robot: str) -> Path:
    """A new campaign's directory under ``base``: ``<robot>-<UTC time>``, with ``-2``, ``-3``...
    appended when a campaign started in the same second already has that name."""
    stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime())
    directory = base / f"{robot}-{stamp}"
    n = 2
    while directory.exists():
        directory = base / f"{robot}-{stamp}-{n}"
        n += 1
    return directory


def prepare_directory(directory: Path) -> None:
    """Refuse, before anything moves, an output directory that cannot hold the campaign."""
    try:
        directory.mkdir(parents=True, exist_ok=True)
        probe = directory / ".write-test"
        probe.write_bytes(b"ok")
        probe.unlink()
    except OSError as exc:
        raise InputError(
            f"output directory {directory}: not writable: {exc.strerror or exc}"
        ) from None
    free = shutil.disk_usage(directory).free
    if free < _MIN_FREE_BYTES:
        raise InputError(
            f"output directory {directory}: only {free // 2**20} MiB free, need {_MIN_FREE_BYTES // 2**20}"
        )


def segment_path(directory: Path) -> Path:
    """The next recording segment of the campaign in ``directory`` (``campaign-NNN.mcap``)."""
    existing = sorted(directory.glob("campaign-*.mcap"))
    return directory / f"campaign-{len(existing) + 1:03d}.mcap"


def keep_plan(directory: Path, plan: Plan) -> None:
    """``plan`` as ``directory``'s ``plan.yaml``: the plan its campaign runs, and the one a
    resume runs. Before anything is recorded, a ``plan.yaml`` already there must be that plan:
    one of another (a user's file, an earlier start into the directory) is refused, not kept as
    the record of a campaign that ran another plan, and not overwritten. Once recorded, the file
    is the campaign's own (``Campaign.resume`` runs it)."""
    stored = directory / "plan.yaml"
    if not stored.exists():
        stored.write_text(yaml.safe_dump(plan.document(), sort_keys=False), encoding="utf-8")
        return
    if any(directory.glob("campaign-*.mcap")):
        return
    try:
        same = validate(read_yaml(stored), str(stored)).document() == plan.document()
    except InputError:
        same = False
    if not same:
        raise InputError(
            f"{stored}: another plan than this campaign's; a campaign directory keeps the plan "
            "it runs: choose another directory, or remove that file"
        )
