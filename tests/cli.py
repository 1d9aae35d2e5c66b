"""Run the real ``katanad`` CLI as a subprocess, as a user would."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Mapping


def run_katanad(
    *args: str, timeout: float = 120, env: Mapping[str, str] | None = None
) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "katanad", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
        env=None if env is None else dict(env),
    )
