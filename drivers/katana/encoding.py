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
        raise ValueError(f"{what} {i} = {v[i]!r} does not fit a REAL32 (|x| <= {REAL32_MAX:.3e})")


# -- Transitional (issue 11): the model-side mapping, owned by ``katanad.arm.coding``. -----------
# The CANopen driver and the arm emulator still convert here until they speak counts and raw
# records only; then this section goes.
from collections.abc import Mapping  # noqa: E402

from katanad.kinematics.model import JOINT_LIMITS, LINKS, N_PARAMETERS  # noqa: E402

from ..arrays import IntArray  # noqa: E402
from .cia402 import ALL_NODES  # noqa: E402

MODEL_SHIFT_DEG: FloatArray = JOINT_LIMITS[:, 0] - np.minimum(
    ANGLE_OFFSET_DEG, ANGLE_OFFSET_DEG + ANGLE_RANGE_DEG
)


def counts_to_model(counts: NDArray[np.generic] | Sequence[float]) -> FloatArray:
    angle: FloatArray = kni_angle(counts) + MODEL_SHIFT_DEG
    return angle


def model_to_counts_exact(q_deg: NDArray[np.generic] | Sequence[float]) -> FloatArray:
    return kni_counts(np.asarray(q_deg, dtype=float) - MODEL_SHIFT_DEG)


def model_to_counts(q_deg: NDArray[np.generic] | Sequence[float]) -> IntArray:
    return np.rint(model_to_counts_exact(q_deg)).astype(np.int64)


_ENDS = model_to_counts_exact(JOINT_LIMITS.T).T
SOFT_LIMITS_COUNTS: IntArray = np.stack(
    [np.floor(_ENDS.min(axis=1)), np.ceil(_ENDS.max(axis=1))], axis=1
).astype(np.int64)
SLOT_INDICES: Mapping[int, tuple[int | None, ...]] = {
    link.joint: (link.alpha, link.a, link.theta, link.d, link.beta)
    for link in LINKS
    if link.joint in ALL_NODES
}


def link_records(params: FloatArray) -> dict[int, tuple[float, ...]]:
    p = np.asarray(params, dtype=float)
    if p.shape != (N_PARAMETERS,):
        raise ValueError(f"a parameter vector has {N_PARAMETERS} entries, got shape {p.shape}")
    check_real32(p, "parameter")
    p = as_real32(p)
    return {
        node: tuple(0.0 if i is None else float(p[i]) for i in slots)
        for node, slots in SLOT_INDICES.items()
    }


def params_from_records(records: Mapping[int, Sequence[float]]) -> FloatArray:
    p = np.zeros(N_PARAMETERS)
    for node, slots in SLOT_INDICES.items():
        for i, value in zip(slots, records[node], strict=True):
            if i is not None:
                p[i] = value
    return p
