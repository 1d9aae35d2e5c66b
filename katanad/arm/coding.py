"""Encoder counts <-> model joint angles, and the 23-parameter model <-> the nodes' link records.

A KNI angle (``katanad.drivers.katana.encoding``) is shifted by a fixed per-joint amount onto the
paper's model zero, chosen so each joint's KNI range lands exactly on Table 1's joint limits. The
23-vector is spread over the nodes' five-value records by the model's link table: each node holds
its link's (alpha, a, theta, d, beta), a slot without such a parameter holds 0. All functions are
vectorised over leading axes (..., 5).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from numpy.typing import NDArray

from katanad.drivers.arrays import IntArray
from katanad.drivers.katana.cia402 import ALL_NODES
from katanad.drivers.katana.encoding import (
    ANGLE_OFFSET_DEG,
    ANGLE_RANGE_DEG,
    as_real32,
    check_real32,
    kni_angle,
    kni_counts,
)
from katanad.kinematics.model import (
    JOINT_LIMITS,
    LINKS,
    N_EFFECTS,
    N_JOINTS,
    N_PARAMETERS,
    FloatArray,
)

#: model angle = KNI angle + shift; maps each KNI range onto the Table 1 limits.
MODEL_SHIFT_DEG: FloatArray = JOINT_LIMITS[:, 0] - np.minimum(
    ANGLE_OFFSET_DEG, ANGLE_OFFSET_DEG + ANGLE_RANGE_DEG
)


def counts_to_model(counts: NDArray[np.generic] | Sequence[float]) -> FloatArray:
    """Model joint angles (deg) of encoder readings (counts, integer or physical fractional)."""
    angle: FloatArray = kni_angle(counts) + MODEL_SHIFT_DEG
    return angle


def model_to_counts_exact(q_deg: NDArray[np.generic] | Sequence[float]) -> FloatArray:
    """Encoder position (fractional counts) of model joint angles (deg)."""
    return kni_counts(np.asarray(q_deg, dtype=float) - MODEL_SHIFT_DEG)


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


def as_stored(params: FloatArray) -> FloatArray:
    """The parameter vector as the nodes hold it (REAL32), so read-back compares exactly."""
    return as_real32(params)


def link_records(params: FloatArray) -> dict[int, tuple[float, ...]]:
    """Per node, the five 0x2100 values of ``params``; slots without a parameter hold 0.

    A value a REAL32 cannot hold is refused (ValueError) here, before any record exists.
    """
    p = np.asarray(params, dtype=float)
    if p.shape != (N_PARAMETERS,):
        raise ValueError(f"a parameter vector has {N_PARAMETERS} entries, got shape {p.shape}")
    check_real32(p, "parameter")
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


def effect_records(effects: FloatArray | None) -> dict[int, tuple[float, float]]:
    """Per joint node, its 0x2103 values (compliance, backlash) of the 10 joint effects (None:
    all zero). A value a REAL32 cannot hold is refused (ValueError) here."""
    e = np.zeros(N_EFFECTS) if effects is None else np.asarray(effects, dtype=float)
    if e.shape != (N_EFFECTS,):
        raise ValueError(f"the joint effects are {N_EFFECTS} values, got shape {e.shape}")
    check_real32(e, "joint effect")
    e = as_real32(e)
    return {j: (float(e[j - 1]), float(e[N_JOINTS + j - 1])) for j in range(1, N_JOINTS + 1)}


def effects_from_records(records: Mapping[int, Sequence[float]]) -> FloatArray:
    """The 10 joint effects from every joint node's 0x2103 values."""
    joints = range(1, N_JOINTS + 1)
    return np.array([records[j][0] for j in joints] + [records[j][1] for j in joints])
