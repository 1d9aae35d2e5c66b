"""Progress of long work, for people who wait on it.

Quiet for quick work: nothing is passed on in the first second, so a 118-pose plan stays
silent; after that the latest state at most once a second, so a 1000-pose plan shows that it
lives. ``Throttled`` wraps any sink (a terminal line, a campaign's progress messages).
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable


class Throttled:
    """A callable taking one short progress message and passing some of them to ``sink``."""

    def __init__(
        self,
        sink: Callable[[str], None],
        quiet_s: float = 1.0,
        every_s: float = 1.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.sink = sink
        self.quiet_s = quiet_s
        self.every_s = every_s
        self.clock = clock
        self.started = clock()
        self.passed: float | None = None

    def __call__(self, message: str) -> None:
        now = self.clock()
        if now - self.started < self.quiet_s:
            return
        if self.passed is not None and now - self.passed < self.every_s:
            return
        self.sink(message)
        self.passed = now


def stderr_line(prefix: str) -> Callable[[str], None]:
    """A sink printing ``<prefix>: <message>`` on stderr."""

    def show(message: str) -> None:
        print(f"{prefix}: {message}", file=sys.stderr, flush=True)

    return show
