"""Run the real ``katanad`` CLI as a subprocess, as a user would."""

from __future__ import annotations

import os
import resource
import signal
import subprocess
import sys
import time
from collections.abc import Mapping
from pathlib import Path

from katanad.recording.reader import read_recording


def run_katanad(
    *args: str,
    timeout: float = 120,
    env: Mapping[str, str] | None = None,
    address_space: int | None = None,
) -> subprocess.CompletedProcess[str]:
    """``katanad ARGS`` as a subprocess; ``address_space`` (bytes) caps its memory."""

    def cap() -> None:
        assert address_space is not None
        resource.setrlimit(resource.RLIMIT_AS, (address_space, address_space))

    return subprocess.run(
        [sys.executable, "-m", "katanad", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
        env=None if env is None else dict(env),
        preexec_fn=None if address_space is None else cap,
    )


def run_python(
    source: str, *args: str, timeout: float = 60, env: Mapping[str, str] | None = None
) -> subprocess.CompletedProcess[str]:
    """``python -c SOURCE ARGS`` as a subprocess: a piece of katanad in a process of its own."""
    return subprocess.run(
        [sys.executable, "-c", source, *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
        env=None if env is None else dict(env),
    )


def kill_campaign_after(plan: Path, directory: Path, poses: int = 30) -> None:
    """``katanad run-campaign PLAN --out DIR`` as its own process, killed with SIGKILL once its
    first segment holds ``poses`` measured poses (within 90 s)."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "katanad", "run-campaign", str(plan), "--out", str(directory)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.monotonic() + 90
        measured = 0
        while time.monotonic() < deadline and measured < poses and proc.poll() is None:
            time.sleep(0.2)
            segment = directory / "campaign-001.mcap"
            if segment.exists():
                measured = len(read_recording(segment).poses)
        assert measured >= poses
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=30)
