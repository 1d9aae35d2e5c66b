"""Where a campaign is kept: its directory's name, and the checks before anything moves."""

from __future__ import annotations

import shutil
import time
from pathlib import Path

from katanad.errors import InputError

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
