"""What the Katana 450's encoders and link records are, as the arm itself defines them.

The encoder mapping is KNI's ``katana6M180`` configuration (``protocols/katana450/README.md``):
``kni = angleOffset - (enc - encoderOffset) * 360 / (encodersPerCycle * rotationDirection)``.
Which model angle a KNI angle is, and which parameter a record slot holds, is the application's
business (``katanad.arm.coding``). All functions are vectorised over leading axes (..., 5).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from ..arrays import FloatArray

# KNI katana6M180, joints 1-5.
ENCODER_OFFSET = np.array([31000, -31000, -31000, 31000, 31000], dtype=float)
ENCODERS_PER_CYCLE = np.array([51200, 94976, 47488, 51200, 51200], dtype=float)
ANGLE_OFFSET_DEG = np.array([6.65, 124.25, 52.7, 63.5, 8.5])
ANGLE_RANGE_DEG = np.array([339.0, -132.0, 245.0, 224.0, 336.0])
ROTATION_DIRECTION = np.array([1.0, 1.0, -1.0, 1.0, 1.0])

#: Signed encoder counts per degree of KNI angle (negative: counts fall as the angle rises).
COUNTS_PER_DEG: FloatArray = -ENCODERS_PER_CYCLE * ROTATION_DIRECTION / 360.0

#: Values in one node's 0x2100 link-parameter record (alpha, a, theta, d, beta).
RECORD_SLOTS = 5
#: The largest magnitude a node's REAL32 (IEEE 754 single) holds; beyond it lies infinity.
REAL32_MAX = float(np.finfo(np.float32).max)


def kni_angle(counts: NDArray[np.generic] | Sequence[float]) -> FloatArray:
    """KNI joint angles (deg) of encoder readings (counts, integer or physical fractional)."""
    c = np.asarray(counts, dtype=float)
    angle: FloatArray = ANGLE_OFFSET_DEG - (c - ENCODER_OFFSET) * 360.0 / (
        ENCODERS_PER_CYCLE * ROTATION_DIRECTION
    )
    return angle


def kni_counts(angle_deg: NDArray[np.generic] | Sequence[float]) -> FloatArray:
    """Encoder position (fractional counts) of KNI joint angles (deg)."""
    counts: FloatArray = (
        ENCODER_OFFSET + (np.asarray(angle_deg, dtype=float) - ANGLE_OFFSET_DEG) * COUNTS_PER_DEG
    )
    return counts


def as_real32(values: NDArray[np.generic] | Sequence[float]) -> FloatArray:
    """``values`` as the nodes hold them (REAL32), so a read-back compares exactly."""
    stored: FloatArray = np.asarray(values, dtype=np.float32).astype(float)
    return stored


def check_real32(values: NDArray[np.generic] | Sequence[float], what: str = "value") -> None:
    """Refuse (ValueError) a value a REAL32 cannot hold: non-finite, or beyond ``REAL32_MAX``,
    which would arrive as infinity. The last check before the bus, whoever the caller is."""
    v = np.asarray(values, dtype=float).ravel()
    unfit = ~(np.abs(v) <= REAL32_MAX)  # NaN included
    if np.any(unfit):
        i = int(np.argmax(unfit))
        raise ValueError(
            f"{what} {i} = {float(v[i])!r} does not fit a REAL32 (|x| <= {REAL32_MAX:.3e})"
        )
