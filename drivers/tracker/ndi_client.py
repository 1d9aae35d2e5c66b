"""NDI Combined API client over TCP: set-up sequence, BX polling, tool frames.

After each (re)connect the client runs INIT, PHSR:02 + PINIT, PHSR:03 + PENA, picks the tool
handle from PHSR:04 and sends TSTART; ``close`` sends TSTOP.
"""

from __future__ import annotations

import time

import numpy as np

from ..arrays import FloatArray
from .connection import ReconnectingClient
from .errors import TrackerError, TrackerTimeoutError
from .measurement import TrackerFrame
from .ndi import (
    BX_HEADER_SIZE,
    BX_MAGIC,
    BX_NOT_NORMALLY_REPORTED,
    BX_TRANSFORMS,
    DEFAULT_PORT,
    HANDLE_DISABLED,
    HANDLE_VALID,
    PHSR_ENABLED,
    PHSR_NOT_ENABLED,
    PHSR_NOT_INITIALISED,
    BxHandle,
    BxReply,
    bx_body_length,
    decode_bx,
    decode_phsr,
    decode_reply,
    encode_command,
)

_MAX_ASCII_REPLY = 4096


class NdiClient(ReconnectingClient):
    """A tracker speaking the NDI Combined API (e.g. a Vega on port 8765, or the emulator).

    ``handle`` selects the tool's port handle; by default the first enabled one.
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = DEFAULT_PORT,
        *,
        handle: int | None = None,
        reply_options: int = BX_TRANSFORMS | BX_NOT_NORMALLY_REPORTED,
        timeout_s: float = 2.0,
        reconnect_timeout_s: float = 5.0,
        poll_interval_s: float = 0.002,
    ) -> None:
        super().__init__(host, port, timeout_s=timeout_s, reconnect_timeout_s=reconnect_timeout_s)
        if not reply_options & BX_TRANSFORMS:
            raise ValueError("BX reply options must include 0x0001 (transformations)")
        self.reply_options = reply_options
        self._wanted_handle = handle
        self.handle: int | None = None
        self._poll_interval_s = poll_interval_s
        self._last_frame: int | None = None

    def command(self, name: str, params: str = "") -> str:
        """Send one ASCII command and return its reply payload (``ERRORxx`` raises)."""
        return self._call(lambda: self._command(name, params))

    def bx(self) -> BxReply:
        """One BX poll with this client's reply options."""
        return self._call(self._bx)

    def next_frame(self, timeout_s: float) -> TrackerFrame:
        """The tool's next frame (a frame number not seen before), polling BX until it comes."""
        deadline = time.monotonic() + timeout_s
        while True:
            reply = self.bx()
            entry = self._tool_entry(reply)
            if entry.frame != self._last_frame:
                self._last_frame = entry.frame
                return _tool_frame(entry)
            if time.monotonic() >= deadline:
                raise TrackerTimeoutError(f"no new tracker frame within {timeout_s} s")
            time.sleep(self._poll_interval_s)

    def discard_pending(self) -> None:
        """Nothing to skip: BX always answers with the tracker's latest frame."""

    def _command(self, name: str, params: str) -> str:
        self._conn.send(encode_command(name, params), self.timeout_s)
        raw = self._conn.read_until(b"\r", self.timeout_s, _MAX_ASCII_REPLY)
        return decode_reply(raw, f"{name}:{params}")

    def _bx(self) -> BxReply:
        command = f"BX:{self.reply_options:04X}"
        self._conn.send(encode_command("BX", f"{self.reply_options:04X}"), self.timeout_s)
        start = self._conn.read_exact(2, self.timeout_s)
        if start != BX_MAGIC:  # an ASCII reply, normally ERRORxx
            rest = self._conn.read_until(b"\r", self.timeout_s, _MAX_ASCII_REPLY)
            payload = decode_reply(start + rest, command)
            raise TrackerError(f"tracker answered {command!r} with ASCII {payload!r}")
        header = start + self._conn.read_exact(BX_HEADER_SIZE - 2, self.timeout_s)
        body = self._conn.read_exact(bx_body_length(header) + 2, self.timeout_s)
        return decode_bx(header + body, self.reply_options)

    def _handshake(self) -> None:
        self._command("INIT", "")
        for h in decode_phsr(self._command("PHSR", f"{PHSR_NOT_INITIALISED:02X}")):
            self._command("PINIT", f"{h.handle:02X}")
        for h in decode_phsr(self._command("PHSR", f"{PHSR_NOT_ENABLED:02X}")):
            self._command("PENA", f"{h.handle:02X}D")
        enabled = [h.handle for h in decode_phsr(self._command("PHSR", f"{PHSR_ENABLED:02X}"))]
        if self._wanted_handle is not None and self._wanted_handle not in enabled:
            raise TrackerError(
                f"port handle {self._wanted_handle:02X} is not enabled (enabled: {enabled})"
            )
        if not enabled:
            raise TrackerError("tracker reports no enabled tool")
        self.handle = self._wanted_handle if self._wanted_handle is not None else enabled[0]
        self._command("TSTART", "")

    def _goodbye(self) -> None:
        self._command("TSTOP", "")

    def _tool_entry(self, reply: BxReply) -> BxHandle:
        for entry in reply.handles:
            if entry.handle == self.handle:
                if entry.status == HANDLE_DISABLED:
                    raise TrackerError(f"tool handle {entry.handle:02X} is disabled")
                return entry
        raise TrackerError(f"BX reply has no entry for tool handle {self.handle}")


def quaternion_matrix(q: FloatArray) -> FloatArray:
    """Rotation matrix of a quaternion (q0 qx qy qz, normalised here): the closed form, which
    for one frame is an order of magnitude cheaper than building a scipy Rotation."""
    w, x, y, z = q / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def _tool_frame(entry: BxHandle) -> TrackerFrame:
    """A BX handle entry as a tracker frame (missing handle: an invalid frame)."""
    frame = int(entry.frame or 0)
    now = time.time()
    if entry.status != HANDLE_VALID or entry.quaternion is None or entry.translation is None:
        return TrackerFrame(frame, now, valid=False, reason=f"tool {entry.handle:02X} missing")
    quaternion = np.array(entry.quaternion)
    return TrackerFrame(
        frame,
        now,
        valid=True,
        position=np.array(entry.translation),
        rotation=quaternion_matrix(quaternion),
        rms_mm=float(entry.rms or 0.0),
        quaternion=quaternion,
    )
