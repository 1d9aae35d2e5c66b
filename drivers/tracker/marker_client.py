"""Client of the raw-marker JSONL stream; fits the rigid body itself."""

from __future__ import annotations

from .connection import ReconnectingClient
from .errors import RigidFitError
from .markers import (
    MAX_LINE_BYTES,
    SUBSCRIBE_LINE,
    MarkerFrame,
    decode_marker_line,
)
from .measurement import TrackerFrame
from .ndi import DEFAULT_PORT
from .rigid import (
    DEFAULT_GEOMETRY,
    DEFAULT_MAX_RMS_MM,
    MarkerGeometry,
    fit_tool_pose,
)


class MarkerStreamClient(ReconnectingClient):
    """A bridge (or the emulator) streaming raw marker coordinates, one JSON object per line."""

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = DEFAULT_PORT,
        *,
        geometry: MarkerGeometry = DEFAULT_GEOMETRY,
        max_rms_mm: float = DEFAULT_MAX_RMS_MM,
        timeout_s: float = 2.0,
        reconnect_timeout_s: float = 5.0,
    ) -> None:
        super().__init__(host, port, timeout_s=timeout_s, reconnect_timeout_s=reconnect_timeout_s)
        self.geometry = geometry
        self.max_rms_mm = max_rms_mm

    def read_markers(self, timeout_s: float) -> MarkerFrame:
        """The next line of the stream, decoded."""
        return self._call(lambda: self._read(timeout_s))

    def next_frame(self, timeout_s: float) -> TrackerFrame:
        """The next frame with the fitted tool pose, or invalid with the fit's rejection."""
        return frame_from_markers(self.read_markers(timeout_s), self.geometry, self.max_rms_mm)

    def discard_pending(self) -> None:
        """Skip the lines already received (they may predate the arm's last move)."""
        self._call(lambda: self._conn.discard_complete(b"\n"))

    def _read(self, timeout_s: float) -> MarkerFrame:
        line = self._conn.read_until(b"\n", timeout_s, MAX_LINE_BYTES)
        return decode_marker_line(line, self.geometry.count)

    def _handshake(self) -> None:
        self._conn.send(SUBSCRIBE_LINE, self.timeout_s)


def frame_from_markers(
    markers: MarkerFrame, geometry: MarkerGeometry, max_rms_mm: float
) -> TrackerFrame:
    """Fit one raw frame; a missing marker or a bad fit gives an invalid frame saying why."""
    try:
        rotation, position, rms = fit_tool_pose(markers.markers, geometry, max_rms_mm)
    except RigidFitError as exc:
        return TrackerFrame(
            markers.frame, markers.timestamp, valid=False, reason=str(exc), markers=markers.markers
        )
    return TrackerFrame(
        markers.frame,
        markers.timestamp,
        valid=True,
        position=position,
        rotation=rotation,
        rms_mm=rms,
        markers=markers.markers,
    )
