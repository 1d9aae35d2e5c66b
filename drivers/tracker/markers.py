"""Codec of the raw-marker JSONL stream (protocols/tracker/README.md, "Raw-marker stream").

One JSON object per line: ``{"timestamp": s, "frame": n, "markers": [[x, y, z] | null, ...]}``,
coordinates in mm in the tracker frame, ``null`` for an occluded marker.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass

import numpy as np

from ..arrays import FloatArray
from .errors import TrackerProtocolError

#: The line a client sends first; a server that speaks only this protocol may ignore it.
SUBSCRIBE_LINE = b'{"subscribe": "markers"}\n'
MAX_LINE_BYTES = 64 * 1024


@dataclass(frozen=True)
class MarkerFrame:
    """Raw markers of one frame: (M, 3) mm in the tracker frame, NaN rows where occluded."""

    frame: int
    timestamp: float
    markers: FloatArray


def encode_marker_line(frame: MarkerFrame) -> bytes:
    """One JSONL line (with its newline)."""
    markers = [
        None if not np.all(np.isfinite(m)) else [round(float(v), 6) for v in m]
        for m in frame.markers
    ]
    obj = {"timestamp": round(frame.timestamp, 6), "frame": frame.frame, "markers": markers}
    return json.dumps(obj, separators=(",", ":")).encode() + b"\n"


def decode_marker_line(line: bytes, marker_count: int) -> MarkerFrame:
    """Parse one line, checking it has ``marker_count`` markers of three finite numbers or null."""
    try:
        obj = json.loads(line)
    except (ValueError, UnicodeDecodeError) as exc:
        raise TrackerProtocolError(f"marker line is not JSON: {line[:80]!r}") from exc
    if not isinstance(obj, dict):
        raise TrackerProtocolError(f"marker line is not a JSON object: {line[:80]!r}")
    frame, timestamp, markers = obj.get("frame"), obj.get("timestamp"), obj.get("markers")
    if not isinstance(frame, int) or isinstance(frame, bool) or frame < 0:
        raise TrackerProtocolError(f"marker line needs a non-negative integer 'frame': {obj!r}")
    if not isinstance(timestamp, int | float) or not _is_number(timestamp):
        raise TrackerProtocolError(f"marker line needs a numeric 'timestamp': {obj!r}")
    if not isinstance(markers, list) or len(markers) != marker_count:
        raise TrackerProtocolError(
            f"frame {frame}: 'markers' must list {marker_count} markers, got {markers!r}"
        )
    out = np.full((marker_count, 3), np.nan)
    for i, marker in enumerate(markers):
        if marker is None:
            continue
        if not (isinstance(marker, list) and len(marker) == 3 and all(map(_is_number, marker))):
            raise TrackerProtocolError(
                f"frame {frame}: marker {i} must be [x, y, z] in mm or null, got {marker!r}"
            )
        out[i] = marker
    return MarkerFrame(frame, float(timestamp), out)


def _is_number(value: object) -> bool:
    return (
        isinstance(value, int | float)
        and not isinstance(value, bool)
        and math.isfinite(float(value))
    )
