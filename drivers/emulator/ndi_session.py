"""The tracker emulator's NDI side: one connection's set-up state machine and its replies.

The set-up sequence (INIT, PHSR, PINIT, PENA, TSTART) and its errors follow the NDI combined API
as far as the client uses it; BX replies carry the latest frame fitted as a rigid body
(translation = tool point, quaternion of the tool rotation, RMS of the fit).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

from scipy.spatial.transform import Rotation

from ..tracker.errors import CrcError, RigidFitError, TrackerProtocolError
from ..tracker.markers import MarkerFrame
from ..tracker.ndi import (
    HANDLE_DISABLED,
    HANDLE_MISSING,
    HANDLE_VALID,
    PHSR_ALL,
    PHSR_ENABLED,
    PHSR_NOT_ENABLED,
    PHSR_NOT_INITIALISED,
    PHSR_TO_FREE,
    PORT_ENABLED,
    PORT_INITIALISED,
    PORT_OCCUPIED,
    BxHandle,
    BxReply,
    PortHandle,
    decode_command,
    encode_bx,
    encode_error,
    encode_phsr,
    encode_reply,
    parse_bx_options,
)
from ..tracker.rigid import MarkerGeometry, fit_tool_pose


class NdiSession:
    """One NDI connection's state (INIT, the tool's port handle, tracking mode) and its replies."""

    def __init__(self, handle: int) -> None:
        self.handle = handle
        self.initialised = False
        self.tracking = False
        self.port_status = PORT_OCCUPIED

    def reply(
        self,
        line: bytes,
        latest_frame: Callable[[], MarkerFrame | None],
        geometry: MarkerGeometry,
        max_fit_rms_mm: float,
    ) -> tuple[bytes, bool]:
        """The reply to the command ``line`` and whether it carries a frame (a BX reply).
        ``latest_frame()`` is what BX reports, fitted as ``geometry`` within ``max_fit_rms_mm``."""
        try:
            command = decode_command(line)
        except TrackerProtocolError as exc:
            return encode_error(0x04 if isinstance(exc, CrcError) else 0x01), False
        if command.name == "BX":
            if not self.tracking:
                return encode_error(0x0C), False
            try:
                options = parse_bx_options(command.params)
            except TrackerProtocolError:
                return encode_error(0x23), False
            return encode_bx(self._bx(latest_frame, geometry, max_fit_rms_mm), options), True
        return self.handle_setup(command.name, command.params), False

    def _bx(
        self,
        latest_frame: Callable[[], MarkerFrame | None],
        geometry: MarkerGeometry,
        max_fit_rms_mm: float,
    ) -> BxReply:
        if self.port_status & PORT_ENABLED == 0:
            return BxReply((BxHandle(self.handle, HANDLE_DISABLED),), 0)
        made = latest_frame()
        frame = made.frame if made is not None else 0  # 0: no frame delivered yet
        missing = BxHandle(self.handle, HANDLE_MISSING, port_status=self.port_status, frame=frame)
        if made is None:
            return BxReply((missing,), 0)
        try:
            rotation, position, rms = fit_tool_pose(made.markers, geometry, max_fit_rms_mm)
        except RigidFitError:
            return BxReply((missing,), 0)
        q = Rotation.from_matrix(rotation).as_quat(scalar_first=True)
        valid = dataclasses.replace(
            missing,
            status=HANDLE_VALID,
            quaternion=(float(q[0]), float(q[1]), float(q[2]), float(q[3])),
            translation=(float(position[0]), float(position[1]), float(position[2])),
            rms=rms,
        )
        return BxReply((valid,), 0)

    def handle_setup(self, name: str, params: str) -> bytes:
        """The reply to a non-BX command."""
        if name == "INIT":
            self.initialised, self.tracking, self.port_status = True, False, PORT_OCCUPIED
            return encode_reply("OKAY")
        if name not in ("PHSR", "PINIT", "PENA", "TSTART", "TSTOP"):
            return encode_error(0x01)
        if not self.initialised:
            return encode_error(0x10)
        if name == "PHSR":
            return self._phsr(params)
        if name == "TSTART":
            if self.tracking:
                return encode_error(0x0C)
            self.tracking = True
            return encode_reply("OKAY")
        if name == "TSTOP":
            self.tracking = False
            return encode_reply("OKAY")
        if self.tracking:  # PINIT and PENA are set-up mode commands
            return encode_error(0x0C)
        if len(params) < 2 or params[:2].upper() != f"{self.handle:02X}":
            return encode_error(0x08 if len(params) >= 2 else 0x07)
        if name == "PINIT":
            self.port_status |= PORT_INITIALISED
            return encode_reply("OKAY")
        if len(params) != 3 or params[2].upper() not in "SDB":
            return encode_error(0x07)
        if not self.port_status & PORT_INITIALISED:
            return encode_error(0x0E)
        self.port_status |= PORT_ENABLED
        return encode_reply("OKAY")

    def _phsr(self, params: str) -> bytes:
        option = int(params, 16) if len(params) == 2 and _is_hex(params) else PHSR_ALL
        if (params and (len(params) != 2 or not _is_hex(params))) or option > PHSR_ENABLED:
            return encode_error(0x23)
        initialised = bool(self.port_status & PORT_INITIALISED)
        enabled = bool(self.port_status & PORT_ENABLED)
        listed = {
            PHSR_ALL: True,
            PHSR_TO_FREE: False,
            PHSR_NOT_INITIALISED: not initialised,
            PHSR_NOT_ENABLED: initialised and not enabled,
            PHSR_ENABLED: enabled,
        }[option]
        handles = [PortHandle(self.handle, self.port_status)] if listed else []
        return encode_reply(encode_phsr(handles))


def _is_hex(text: str) -> bool:
    return all(c in "0123456789abcdefABCDEF" for c in text)
