"""TCP plumbing shared by the tracker clients: deadlines on every read, bounded reconnect.

A read that passes its deadline drops the socket (a late reply would desync the stream) and
raises :class:`TrackerTimeoutError`; a peer that closes or resets raises
:class:`ConnectionLostError`.
:class:`ReconnectingClient` reconnects after a lost connection, waiting at most
``reconnect_timeout_s``, re-runs the protocol's handshake and retries the operation once.
"""

from __future__ import annotations

import contextlib
import socket
import time
from collections.abc import Callable
from types import TracebackType
from typing import Self, TypeVar

from .errors import (
    ConnectionLostError,
    TrackerConnectionError,
    TrackerError,
    TrackerProtocolError,
    TrackerTimeoutError,
)

T = TypeVar("T")
_RECV_CHUNK = 65536


class Connection:
    """One TCP connection with a receive buffer; every operation has a timeout."""

    def __init__(self, host: str, port: int) -> None:
        self.host = host
        self.port = port
        self._sock: socket.socket | None = None
        self._buffer = bytearray()

    @property
    def connected(self) -> bool:
        """Whether a socket is open (the peer may still have gone: reads find out)."""
        return self._sock is not None

    def connect(self, timeout_s: float) -> None:
        """Open the socket (``OSError`` when refused or unreachable within ``timeout_s``)."""
        self.close()
        self._sock = socket.create_connection((self.host, self.port), timeout=timeout_s)
        self._sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

    def close(self) -> None:
        """Close the socket and forget buffered bytes; harmless when already closed."""
        if self._sock is not None:
            self._sock.close()
            self._sock = None
        self._buffer.clear()

    def send(self, data: bytes, timeout_s: float) -> None:
        """Send all of ``data``."""
        sock = self._require()
        try:
            sock.settimeout(timeout_s)
            sock.sendall(data)
        except TimeoutError as exc:
            self.close()
            message = f"{self._name()}: send timed out after {timeout_s} s"
            raise TrackerTimeoutError(message) from exc
        except OSError as exc:
            self.close()
            message = f"{self._name()}: connection lost while sending: {exc}"
            raise ConnectionLostError(message) from exc

    def read_exact(self, n: int, timeout_s: float) -> bytes:
        """Exactly ``n`` bytes."""
        deadline = time.monotonic() + timeout_s
        while len(self._buffer) < n:
            self._fill(deadline, f"{n} bytes")
        return self._take(n)

    def read_until(self, terminator: bytes, timeout_s: float, max_bytes: int) -> bytes:
        """Bytes up to and including the first ``terminator`` (at most ``max_bytes``)."""
        deadline = time.monotonic() + timeout_s
        start = 0
        while (end := self._buffer.find(terminator, start)) < 0:
            if len(self._buffer) > max_bytes:
                self.close()
                raise TrackerProtocolError(
                    f"{self._name()}: no {terminator!r} within {max_bytes} bytes"
                )
            start = max(0, len(self._buffer) - len(terminator) + 1)
            self._fill(deadline, f"a message ending in {terminator!r}")
        return self._take(end + len(terminator))

    def discard_complete(self, terminator: bytes) -> None:
        """Drop every complete message already received (up to the last ``terminator``).

        Reads what the kernel holds without waiting, so a stream reader can skip frames that
        piled up while nobody was reading (e.g. while the arm moved).
        """
        sock = self._require()
        sock.setblocking(False)
        try:
            while True:
                data = sock.recv(_RECV_CHUNK)
                if not data:
                    break  # peer closed: the next read reports it
                self._buffer += data
        except (BlockingIOError, InterruptedError):
            pass
        except OSError as exc:
            self.close()
            raise ConnectionLostError(f"{self._name()}: connection lost: {exc}") from exc
        finally:
            if self._sock is not None:
                self._sock.settimeout(None)
        end = self._buffer.rfind(terminator)
        if end >= 0:
            del self._buffer[: end + len(terminator)]

    def _take(self, n: int) -> bytes:
        chunk = bytes(self._buffer[:n])
        del self._buffer[:n]
        return chunk

    def _fill(self, deadline: float, waiting_for: str) -> None:
        sock = self._require()
        remaining = deadline - time.monotonic()
        try:
            if remaining <= 0:
                raise TimeoutError
            sock.settimeout(remaining)
            data = sock.recv(_RECV_CHUNK)
        except TimeoutError as exc:
            self.close()
            message = f"{self._name()}: timed out waiting for {waiting_for}"
            raise TrackerTimeoutError(message) from exc
        except OSError as exc:
            self.close()
            raise ConnectionLostError(f"{self._name()}: connection lost: {exc}") from exc
        if not data:
            self.close()
            raise ConnectionLostError(f"{self._name()}: tracker closed the connection")
        self._buffer += data

    def _require(self) -> socket.socket:
        if self._sock is None:
            raise ConnectionLostError(f"{self._name()}: not connected")
        return self._sock

    def _name(self) -> str:
        return f"tracker {self.host}:{self.port}"


class ReconnectingClient:
    """Base of the tracker clients: lazy connect, handshake, one retry after a lost connection."""

    def __init__(
        self,
        host: str,
        port: int,
        *,
        timeout_s: float,
        reconnect_timeout_s: float,
        retry_interval_s: float = 0.05,
    ) -> None:
        if timeout_s <= 0 or reconnect_timeout_s < 0:
            raise ValueError("need timeout_s > 0 and reconnect_timeout_s >= 0")
        self._conn = Connection(host, port)
        self.timeout_s = timeout_s
        self.reconnect_timeout_s = reconnect_timeout_s
        self._retry_interval_s = retry_interval_s
        #: How many times a connection (with handshake) has been established.
        self.connections = 0

    def _handshake(self) -> None:
        """Protocol set-up after each connect; subclasses override."""

    def _goodbye(self) -> None:
        """Protocol tear-down before an orderly close; subclasses override."""

    def open(self) -> None:
        """Connect now rather than on first use."""
        self._ensure_open()

    def close(self) -> None:
        """Say goodbye if still connected (errors ignored: the link may be dead) and close."""
        if self._conn.connected:
            with contextlib.suppress(TrackerError):
                self._goodbye()
        self._conn.close()

    def __enter__(self) -> Self:
        self.open()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def _ensure_open(self) -> None:
        if self._conn.connected:
            return
        deadline = time.monotonic() + self.reconnect_timeout_s
        while True:
            try:
                self._conn.connect(max(0.01, min(self.timeout_s, deadline - time.monotonic())))
                self._handshake()
                self.connections += 1
                return
            except (ConnectionLostError, OSError) as exc:
                self._conn.close()
                last_error: Exception = exc
            except BaseException:
                self._conn.close()
                raise
            if time.monotonic() + self._retry_interval_s > deadline:
                raise TrackerConnectionError(
                    f"tracker {self._conn.host}:{self._conn.port} unreachable for "
                    f"{self.reconnect_timeout_s} s: {last_error}"
                ) from last_error
            time.sleep(self._retry_interval_s)

    def _call(self, operation: Callable[[], T]) -> T:
        """Run ``operation``, reconnecting once if the connection turns out to be lost."""
        self._ensure_open()
        try:
            return self._guarded(operation)
        except ConnectionLostError:
            self._ensure_open()
            return self._guarded(operation)

    def _guarded(self, operation: Callable[[], T]) -> T:
        try:
            return operation()
        except TrackerProtocolError:
            self._conn.close()  # the stream position is unknown after bad bytes
            raise
