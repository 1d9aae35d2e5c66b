"""A socketcand-protocol TCP server (raw mode) that serves a python-can virtual channel.

Other processes reach the emulated bus through python-can's ``socketcand`` interface, exactly as
they would reach a CAN adapter behind a real socketcand. That client is strict (it compares each
handshake reply byte for byte): the server greets with exactly ``< hi >``, answers
``< open can0 >`` and ``< rawmode >`` with exactly ``< ok >``, and sends nothing else until the
client can take frames.
It binds 127.0.0.1 only; port 0 picks a free port (read it back from ``port``).
"""

from __future__ import annotations

import contextlib
import logging
import socket
import threading

import can
from can.interfaces.virtual import VirtualBus

log = logging.getLogger(__name__)

#: After ``< rawmode >`` is answered, frames wait until the client has read the ``< ok >``: its
#: first own frame proves that, or this much time has passed. Otherwise a frame could share the
#: client's handshake read and fail it.
_HANDSHAKE_GRACE_S = 0.1
_POLL_S = 0.05
#: Linux's TCP_QUICKACK (re-armed after every read). python-can's client leaves Nagle on unless
#: ``tcp_tune``; with delayed ACKs here, a burst of small frames would stall ~40 ms per burst.
_QUICKACK: int | None = getattr(socket, "TCP_QUICKACK", None)


def format_frame(msg: can.Message) -> str:
    """``< frame ID SECONDS.USECS DATA >``: 3 hex digits for a standard id, 8 for extended."""
    can_id = f"{msg.arbitration_id:08X}" if msg.is_extended_id else f"{msg.arbitration_id:03X}"
    return f"< frame {can_id} {msg.timestamp:.6f} {bytes(msg.data).hex().upper()} >"


def parse_send(command: str) -> can.Message | None:
    """A ``send ID DLC B0 B1 ...`` command (inside the angle brackets) as a CAN message."""
    tokens = command.split()
    if len(tokens) < 3 or tokens[0] != "send":
        return None
    dlc = int(tokens[2], 16)
    data = bytes(int(t, 16) for t in tokens[3 : 3 + dlc])
    return can.Message(
        arbitration_id=int(tokens[1], 16), is_extended_id=len(tokens[1]) > 3, data=data, dlc=dlc
    )


class _Connection:
    """One client: a TCP reader thread (commands -> bus) and a bus reader thread (bus -> TCP)."""

    def __init__(self, conn: socket.socket, channel: str, can_name: str) -> None:
        self.conn = conn
        self.channel = channel
        self.can_name = can_name
        self.stopping = threading.Event()
        self.ready = threading.Event()
        self.bus: VirtualBus | None = None
        self._buffer = ""
        self.tcp_thread = threading.Thread(target=self._serve, name="socketcand-tcp", daemon=True)
        self.bus_thread = threading.Thread(target=self._forward, name="socketcand-bus", daemon=True)
        self.tcp_thread.start()

    def _commands(self) -> str | None:
        """The next ``< ... >`` command's inside, or None when the client has gone."""
        while ">" not in self._buffer:
            chunk = self.conn.recv(4096)
            if not chunk:
                return None
            if _QUICKACK is not None:  # ack now: a Nagle-ing client is waiting for it to send on
                self.conn.setsockopt(socket.IPPROTO_TCP, _QUICKACK, 1)
            self._buffer += chunk.decode("ascii", errors="replace")
        end = self._buffer.index(">")
        start = self._buffer.find("<")
        command = self._buffer[start + 1 : end].strip() if 0 <= start < end else ""
        self._buffer = self._buffer[end + 1 :]
        return command

    def _serve(self) -> None:
        try:
            self.conn.sendall(b"< hi >")
            if self._commands() != f"open {self.can_name}":
                self.conn.sendall(b"< error could not open bus >")
                return
            self.conn.sendall(b"< ok >")
            if self._commands() != "rawmode":
                return
            self.bus = VirtualBus(channel=self.channel)
            self.conn.sendall(b"< ok >")
            self.bus_thread.start()
            while (command := self._commands()) is not None:
                msg = parse_send(command)
                if msg is not None:
                    self.bus.send(msg)
                    self.ready.set()
        except (OSError, ValueError) as exc:
            log.debug("socketcand client ended: %s", exc)
        finally:
            self.stopping.set()

    def _forward(self) -> None:
        assert self.bus is not None
        self.ready.wait(_HANDSHAKE_GRACE_S)
        try:
            while not self.stopping.is_set():
                msg = self.bus.recv(_POLL_S)
                if msg is not None and not (msg.is_error_frame or msg.is_remote_frame):
                    self.conn.sendall(format_frame(msg).encode("ascii"))
        except OSError as exc:
            log.debug("socketcand client ended: %s", exc)
        finally:
            self.stopping.set()

    def close(self) -> None:
        self.stopping.set()
        with contextlib.suppress(OSError):  # the client may be gone already
            self.conn.shutdown(socket.SHUT_RDWR)
        self.tcp_thread.join()
        if self.bus_thread.ident is not None:  # started
            self.bus_thread.join()
        self.conn.close()
        if self.bus is not None:
            self.bus.shutdown()


class SocketcandServer:
    """Serves the virtual channel ``channel`` as socketcand bus ``can_name`` on 127.0.0.1."""

    def __init__(self, channel: str, port: int = 0, can_name: str = "can0") -> None:
        self.channel = channel
        self.can_name = can_name
        self._listener = socket.create_server(("127.0.0.1", port))
        self._listener.settimeout(_POLL_S)
        self.port: int = self._listener.getsockname()[1]
        self._connections: list[_Connection] = []
        self._stopping = threading.Event()
        self._thread = threading.Thread(target=self._accept, name="socketcand-accept", daemon=True)
        self._thread.start()

    def __enter__(self) -> SocketcandServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _accept(self) -> None:
        while not self._stopping.is_set():
            try:
                conn, _ = self._listener.accept()
            except TimeoutError:
                self._reap()
                continue
            except OSError:
                return
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            conn.settimeout(None)
            self._connections.append(_Connection(conn, self.channel, self.can_name))

    def _reap(self) -> None:
        """Release the connections whose client has gone."""
        for connection in [c for c in self._connections if c.stopping.is_set()]:
            connection.close()
            self._connections.remove(connection)

    def close(self) -> None:
        """Stop accepting, drop every client, join every thread."""
        self._stopping.set()
        self._thread.join()
        self._listener.close()
        for connection in self._connections:
            connection.close()
        self._connections.clear()
