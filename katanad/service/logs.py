"""The service's log lines: one per record on stderr, in the form journald wants under systemd."""

from __future__ import annotations

import logging
import os
import sys

_PRIORITIES = {
    logging.DEBUG: 7,
    logging.INFO: 6,
    logging.WARNING: 4,
    logging.ERROR: 3,
    logging.CRITICAL: 2,
}


class _Formatter(logging.Formatter):
    """A record on one line (a multi-line message joined by `` | ``); under journald, prefixed
    with its syslog priority (``<6>``)."""

    def __init__(self, journal: bool) -> None:
        super().__init__("%(message)s" if journal else "%(asctime)s %(levelname)s %(message)s")
        self.journal = journal

    def format(self, record: logging.LogRecord) -> str:
        line = super().format(record).replace("\n", " | ")
        if not self.journal:
            return line
        return f"<{_PRIORITIES.get(record.levelno, 6)}>{line}"


def configure_logging(level: int = logging.INFO) -> None:
    """One line per record on stderr. Under systemd (``$JOURNAL_STREAM``) each line starts with
    its syslog priority (``<6>``) and carries no timestamp: journald adds both."""
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(_Formatter(journal=bool(os.environ.get("JOURNAL_STREAM"))))
    root = logging.getLogger("katanad")
    root.handlers[:] = [handler]
    root.setLevel(level)
    root.propagate = False
