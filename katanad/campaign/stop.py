"""A campaign's stop request, as the exception that unwinds whatever phase it arrives in."""

from __future__ import annotations

import threading
import time

#: How often ``pause`` looks at the stop request: well inside the driver's poll period's latency.
_POLL_S = 0.01


class StopRequested(Exception):  # noqa: N818 - a request, not an error
    """The operator (SIGTERM, Ctrl-C, an abort) asked the campaign to stop: the arm holds, the
    recording is closed, and the campaign can be resumed."""


def pause(stop: threading.Event | None, seconds: float) -> None:
    """Sleep ``seconds``, cut short (raising StopRequested) within 10 ms of ``stop`` being set.

    It polls ``is_set()``, which takes no lock, and never waits on the Event: the CLI sets it
    from a signal handler, which runs on the main thread wherever that thread is. Had it been
    inside ``Event.wait()``, holding the Event's lock (not reentrant), the handler's ``set()``
    would have waited for that lock forever: a Ctrl-C or SIGTERM during a pause hung the
    campaign (tests/test_stop_latency.py)."""
    if stop is None:
        time.sleep(seconds)
        return
    deadline = time.monotonic() + seconds
    while not stop.is_set():
        left = deadline - time.monotonic()
        if left <= 0:
            return
        time.sleep(min(left, _POLL_S))
    raise StopRequested
