"""sd_notify(3), hand-written: datagrams to ``$NOTIFY_SOCKET`` (a no-op outside systemd).

``READY=1`` once bus and tracker are up, ``STATUS=...`` on phase changes, ``WATCHDOG=1`` from the
main loop every half ``$WATCHDOG_USEC``, ``STOPPING=1`` when asked to stop. An abstract socket
name (``@...``) is supported as systemd documents it.
"""

from __future__ import annotations

import os
import socket
import threading
from collections.abc import Mapping


class Notifier:
    """One unix datagram socket to the service manager, if it gave us one."""

    def __init__(self, environ: Mapping[str, str] | None = None) -> None:
        env = os.environ if environ is None else environ
        self._address: str | None = env.get("NOTIFY_SOCKET") or None
        if self._address is not None and self._address.startswith("@"):
            self._address = "\0" + self._address[1:]
        self._socket: socket.socket | None = None
        self._lock = threading.Lock()  # never taken in a signal handler: none sends from one
        self.watchdog_interval_s: float | None = None
        usec, pid = env.get("WATCHDOG_USEC"), env.get("WATCHDOG_PID")
        if usec and usec.isdigit() and int(usec) > 0 and (not pid or pid == str(os.getpid())):
            self.watchdog_interval_s = int(usec) / 2e6

    @property
    def enabled(self) -> bool:
        return self._address is not None

    def send(self, *assignments: str) -> None:
        """Send ``KEY=value`` lines in one datagram; a manager that went away is not our fault."""
        if self._address is None:
            return
        message = "\n".join(a.replace("\n", " ") for a in assignments).encode("utf-8")
        try:
            with self._lock:  # the main loop and the campaign worker both report
                if self._socket is None:
                    self._socket = socket.socket(
                        socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC
                    )
                    self._socket.settimeout(1.0)  # a stuck manager must not stall the loop
                self._socket.sendto(message, self._address)
        except OSError:
            pass

    def ready(self, status: str) -> None:
        self.send("READY=1", f"STATUS={status}", f"MAINPID={os.getpid()}")

    def status(self, status: str) -> None:
        self.send(f"STATUS={status}")

    def watchdog(self) -> None:
        self.send("WATCHDOG=1")

    def stopping(self, status: str) -> None:
        self.send("STOPPING=1", f"STATUS={status}")

    def close(self) -> None:
        with self._lock:
            if self._socket is not None:
                self._socket.close()
                self._socket = None
