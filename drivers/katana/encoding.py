"""Encoder counts <-> model joint angles, and the 23-parameter model <-> the nodes' 0x2100 records.

The encoder mapping is KNI's ``katana6M180`` configuration (DESIGN.md section 6):
``kni = angleOffset - (enc - encoderOffset) * 360 / (encodersPerCycle * rotationDirection)``,
then a fixed per-joint shift onto the paper's model zero, chosen so the KNI range lands exactly on
Table 1's joint limits. All functions are vectorised over leading axes (..., 5).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from numpy.typing import NDArray

from katanad.kinematics.model import JOINT_LIMITS, LINKS, N_PARAMETERS, FloatArray

from .cia402 import ALL_NODES

IntArray = NDArray[np.int64]

# KNI katana6M180, joints 1-5.
ENCODER_OFFSET = np.array([31000, -31000, -31000, 31000, 31000], dtype=float)
ENCODERS_PER_CYCLE = np.array([51200, 94976, 47488, 51200, 51200], dtype=float)
ANGLE_OFFSET_DEG = np.array([6.65, 124.25, 52.7, 63.5, 8.5])
ANGLE_RANGE_DEG = np.array([339.0, -132.0, 245.0, 224.0, 336.0])
ROTATION_DIRECTION = np.array([1.0, 1.0, -1.0, 1.0, 1.0])

#: model angle = KNI angle + shift; maps each KNI range onto the Table 1 limits.
MODEL_SHIFT_DEG: FloatArray = JOINT_LIMITS[:, 0] - np.minimum(
    ANGLE_OFFSET_DEG, ANGLE_OFFSET_DEG + ANGLE_RANGE_DEG
)
#: Signed counts per model degree (negative: counts fall as the angle rises).
COUNTS_PER_DEG: FloatArray = -ENCODERS_PER_CYCLE * ROTATION_DIRECTION / 360.0


def counts_to_model(counts: NDArray[np.generic] | Sequence[float]) -> FloatArray:
    """Model joint angles (deg) of encoder readings (counts, integer or physical fractional)."""
    c = np.asarray(counts, dtype=float)
    kni = ANGLE_OFFSET_DEG - (c - ENCODER_OFFSET) * 360.0 / (
        ENCODERS_PER_CYCLE * ROTATION_DIRECTION
    )
    angle: FloatArray = kni + MODEL_SHIFT_DEG
    return angle


def model_to_counts_exact(q_deg: NDArray[np.generic] | Sequence[float]) -> FloatArray:
    """Encoder position (fractional counts) of model joint angles (deg)."""
    kni = np.asarray(q_deg, dtype=float) - MODEL_SHIFT_DEG
    counts: FloatArray = ENCODER_OFFSET + (kni - ANGLE_OFFSET_DEG) * COUNTS_PER_DEG
    return counts


def model_to_counts(q_deg: NDArray[np.generic] | Sequence[float]) -> IntArray:
    """Nearest encoder counts of model joint angles (what a target position is sent as)."""
    return np.rint(model_to_counts_exact(q_deg)).astype(np.int64)


def _soft_limits() -> IntArray:
    ends = model_to_counts_exact(JOINT_LIMITS.T).T  # (5, 2) counts at the lower/upper limit
    return np.stack([np.floor(ends.min(axis=1)), np.ceil(ends.max(axis=1))], axis=1).astype(
        np.int64
    )


#: Software position limits (0x607D) per joint in counts, rows = joints, columns = (min, max).
SOFT_LIMITS_COUNTS: IntArray = _soft_limits()


def _slot_indices() -> dict[int, tuple[int | None, ...]]:
    """Per node, the parameter-vector index each 0x2100 slot holds (None: no such parameter)."""
    return {
        link.joint: (link.alpha, link.a, link.theta, link.d, link.beta)
        for link in LINKS
        if link.joint in ALL_NODES
    }


SLOT_INDICES: Mapping[int, tuple[int | None, ...]] = _slot_indices()


#: The largest magnitude a node's REAL32 (IEEE 754 single) holds; beyond it lies infinity.
REAL32_MAX = float(np.finfo(np.float32).max)


def as_stored(params: FloatArray) -> FloatArray:
    """The parameter vector as the nodes hold it (REAL32), so read-back compares exactly."""
    stored: FloatArray = np.asarray(params, dtype=np.float32).astype(float)
    return stored


def link_records(params: FloatArray) -> dict[int, tuple[float, ...]]:
    """Per node, the five 0x2100 values of ``params``; slots without a parameter hold 0.

    A value a REAL32 cannot hold (non-finite, or beyond ``REAL32_MAX``, which would arrive as
    infinity) is refused here, the last step before the bus, whoever the caller is.
    """
    p = np.asarray(params, dtype=float)
    if p.shape != (N_PARAMETERS,):
        raise ValueError(f"a parameter vector has {N_PARAMETERS} entries, got shape {p.shape}")
    unfit = ~(np.abs(p) <= REAL32_MAX)  # NaN included
    if np.any(unfit):
        i = int(np.argmax(unfit))
        raise ValueError(
            f"parameter {i} = {p[i]!r} does not fit a REAL32 (|x| <= {REAL32_MAX:.3e})"
        )
    p = as_stored(p)
    return {
        node: tuple(0.0 if i is None else float(p[i]) for i in slots)
        for node, slots in SLOT_INDICES.items()
    }


def params_from_records(records: Mapping[int, Sequence[float]]) -> FloatArray:
    """The 23-parameter vector from every node's 0x2100 values (slots without one are ignored)."""
    p = np.zeros(N_PARAMETERS)
    for node, slots in SLOT_INDICES.items():
        for i, value in zip(slots, records[node], strict=True):
            if i is not None:
                p[i] = value
    return p
