"""Progress of long work on stderr, for commands a person waits on.

Quiet for quick work: nothing is printed in the first second, so a 118-pose plan stays silent;
after that the latest state at most once a second, so a 1000-pose plan shows that it lives.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from typing import TextIO


class ProgressLine:
    """A callable taking one short progress message; prints ``<prefix>: <message>`` lines."""

    def __init__(
        self,
        prefix: str,
        quiet_s: float = 1.0,
        every_s: float = 1.0,
        stream: TextIO | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.prefix = prefix
        self.quiet_s = quiet_s
        self.every_s = every_s
        self.stream = stream if stream is not None else sys.stderr
        self.clock = clock
        self.started = clock()
        self.printed: float | None = None

    def __call__(self, message: str) -> None:
        now = self.clock()
        if now - self.started < self.quiet_s:
            return
        if self.printed is not None and now - self.printed < self.every_s:
            return
        print(f"{self.prefix}: {message}", file=self.stream, flush=True)
        self.printed = now
