"""A campaign's stop request, as the exception that unwinds whatever phase it arrives in."""

from __future__ import annotations

import threading
import time


class StopRequested(Exception):  # noqa: N818 - a request, not an error
    """The operator (SIGTERM, Ctrl-C, abort) asked the campaign to stop: the arm holds, the
    recording is closed, and the campaign can be resumed."""


def pause(stop: threading.Event | None, seconds: float) -> None:
    """Sleep ``seconds``, cut short (raising StopRequested) the moment ``stop`` is set."""
    if stop is None:
        time.sleep(seconds)
    elif stop.wait(seconds):
        raise StopRequested
