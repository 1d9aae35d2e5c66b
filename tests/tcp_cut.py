"""A loopback TCP forwarder whose link a test can cut: the fault of a CAN gateway (socketcand) or
its network dying under a client.

``CuttableLink(target_port)`` listens on 127.0.0.1 (a free port, ``port``) and pipes every
connection it accepts to 127.0.0.1:``target_port``. ``cut()`` closes both sides of every
connection at once. ``cut_at(where)`` cuts in the client->server stream: ``where`` sees every
byte the client has sent since the call and returns None (go on) or an offset into those bytes;
everything before the offset is forwarded, then the link is cut. So a test can cut just before
or just after the N-th frame of some kind. ``act_at(where, action)`` runs ``action`` there
instead (e.g. signals the client) and forwards on. Nothing leaves the loopback interface.
"""

from __future__ import annotations

import contextlib
import socket
import threading
from collections.abc import Callable

_CHUNK = 4096

#: Given the client's bytes so far, None or the offset at which to cut.
CutPoint = Callable[[bytes], int | None]


class CuttableLink:
    def __init__(self, target_port: int) -> None:
        self.target_port = target_port
        self._listener = socket.create_server(("127.0.0.1", 0))
        self._listener.settimeout(0.05)  # accept() wakes up to see close()
        self.port: int = self._listener.getsockname()[1]
        self._closing = threading.Event()
        self._lock = threading.Lock()
        self._pairs: list[tuple[socket.socket, socket.socket]] = []
        self._threads: list[threading.Thread] = []
        self._where: CutPoint | None = None
        self._action: Callable[[], None] | None = None  # None: cut
        self._sent = bytearray()  # the client's bytes since cut_at(), for ``_where``
        self.was_cut = threading.Event()
        accept = threading.Thread(target=self._accept, name="tcp-cut-accept", daemon=True)
        accept.start()
        self._threads.append(accept)

    def __enter__(self) -> CuttableLink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def cut_at(self, where: CutPoint) -> None:
        self.act_at(where, None)

    def act_at(self, where: CutPoint, action: Callable[[], None] | None) -> None:
        with self._lock:
            self._sent.clear()
            self._where, self._action = where, action
            self.was_cut.clear()

    def cut(self) -> None:
        """Both sides of every connection closed at once, as a dead link looks to each."""
        with self._lock:
            self._where = None
            for pair in list(self._pairs):
                self._close_pair(pair)
            self.was_cut.set()

    def close(self) -> None:
        self._closing.set()
        self.cut()
        for thread in self._threads:
            thread.join(timeout=5)
        self._listener.close()

    def _close_pair(self, pair: tuple[socket.socket, socket.socket]) -> None:
        if pair in self._pairs:
            self._pairs.remove(pair)
        for sock in pair:
            with contextlib.suppress(OSError):
                sock.shutdown(socket.SHUT_RDWR)
            with contextlib.suppress(OSError):
                sock.close()

    def _accept(self) -> None:
        while not self._closing.is_set():
            try:
                client, _ = self._listener.accept()
            except TimeoutError:
                continue
            try:
                server = socket.create_connection(("127.0.0.1", self.target_port), timeout=5)
            except OSError:
                client.close()
                continue
            for sock in (client, server):
                sock.settimeout(None)
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            pair = (client, server)
            with self._lock:
                self._pairs.append(pair)
            for source, sink in pair, pair[::-1]:
                thread = threading.Thread(
                    target=self._pipe, args=(pair, source, sink), name="tcp-cut-pipe", daemon=True
                )
                thread.start()
                self._threads.append(thread)

    def _pipe(
        self, pair: tuple[socket.socket, socket.socket], source: socket.socket, sink: socket.socket
    ) -> None:
        upstream = source is pair[0]
        try:
            while chunk := source.recv(_CHUNK):
                with self._lock:
                    if pair not in self._pairs:
                        return
                    split = None
                    if upstream and self._where is not None:
                        self._sent += chunk
                        offset = self._where(bytes(self._sent))
                        if offset is not None:
                            split = max(len(chunk) - (len(self._sent) - offset), 0)
                    if split is None:
                        sink.sendall(chunk)
                        continue
                    # Sent under the lock: nothing can reply through the link before it is cut.
                    sink.sendall(chunk[:split])
                    action, self._where = self._action, None
                    if action is not None:
                        action()
                        sink.sendall(chunk[split:])
                        continue
                    for each in list(self._pairs):
                        self._close_pair(each)
                    self.was_cut.set()
                    return
        except OSError:
            pass
        with self._lock:  # one side ended or failed: this connection ends with it
            self._close_pair(pair)
