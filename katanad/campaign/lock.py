"""One master per robot: an advisory lock file held for as long as katanad drives the arm.

Two processes sending motion commands to one bus would fight; the second katanad is refused
with the holder's pid. The lock is ``flock`` on ``<dir>/katanad-<robot>.lock`` (``dir``:
``$KATANAD_LOCK_DIR``, else ``/run/lock`` where writable, else the temp directory); the kernel
drops it when the holder dies, even by SIGKILL, so a crash never leaves the robot locked.
"""

from __future__ import annotations

import fcntl
import os
import tempfile
from pathlib import Path
from typing import IO

from katanad.errors import FaultError, InputError


def lock_directory() -> Path:
    configured = os.environ.get("KATANAD_LOCK_DIR")
    if configured:
        return Path(configured)
    run_lock = Path("/run/lock")
    if run_lock.is_dir() and os.access(run_lock, os.W_OK):
        return run_lock
    return Path(tempfile.gettempdir())


class RobotLock:
    """Context manager holding the robot's lock; raises FaultError naming the holder."""

    def __init__(self, robot: str) -> None:
        self.path = lock_directory() / f"katanad-{robot}.lock"
        self._handle: IO[str] | None = None

    def __enter__(self) -> RobotLock:
        try:
            handle = self.path.open("a+", encoding="utf-8")
        except OSError as exc:
            raise InputError(
                f"lock {self.path}: cannot open: {exc.strerror or exc} (KATANAD_LOCK_DIR?)"
            ) from None
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            handle.seek(0)
            holder = handle.read().strip() or "unknown"
            handle.close()
            raise FaultError(
                f"robot {self.path.stem.removeprefix('katanad-')} is in use by katanad pid {holder} "
                f"(lock {self.path}); one master per bus"
            ) from None
        handle.seek(0)
        handle.truncate()
        handle.write(f"{os.getpid()}\n")
        handle.flush()
        self._handle = handle
        return self

    def __exit__(self, *exc: object) -> None:
        if self._handle is not None:
            fcntl.flock(self._handle, fcntl.LOCK_UN)
            self._handle.close()
            self._handle = None
