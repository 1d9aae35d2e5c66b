"""What a tracker client delivers: one tool-pose frame, valid or with the reason it is not."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from ..arrays import FloatArray


def _nan(*shape: int) -> FloatArray:
    return np.full(shape, np.nan)


@dataclass(frozen=True)
class TrackerFrame:
    """One tracker frame in the tracker's own coordinate frame.

    ``position`` is the tool point (mm), ``rotation`` the tool-to-tracker rotation, ``rms_mm``
    the fit residual; all NaN when ``valid`` is false, and ``reason`` then says why. ``markers``
    holds the raw marker coordinates (M, 3), NaN where occluded, when the source sends them.
    ``quaternion`` (q0, qx, qy, qz) is the rotation as the tracker sent it, for a source that
    reports one (NDI), so that it is passed on unchanged; None from a marker fit, which yields
    only the matrix.
    """

    frame: int
    timestamp: float
    valid: bool
    position: FloatArray = field(default_factory=lambda: _nan(3))
    rotation: FloatArray = field(default_factory=lambda: _nan(3, 3))
    rms_mm: float = float("nan")
    reason: str = ""
    markers: FloatArray | None = None
    quaternion: FloatArray | None = None


class FrameSource(Protocol):
    """Anything that yields tracker frames: the NDI client and the raw-marker client."""

    def next_frame(self, timeout_s: float) -> TrackerFrame:
        """The next frame not delivered before, waiting at most ``timeout_s``."""
        ...

    def discard_pending(self) -> None:
        """Forget frames that arrived before now, so the next frame is a fresh one."""
        ...
