"""Encoder counts <-> model joint angles, and the 23-parameter model <-> the nodes' link records.

The model's joint angles are the arm's own: Neuronics' modified-DH angles, as KNI 4.3's kinematics
(``KatanaKinematics6M90G``, ``lib/kinematics``'s ``K4D2mDHAng``) and katana_description define
them (``protocols/katana450/README.md``). Of KNI's motor angle K (``katanad.drivers.katana.encoding``):
q1 = K1 - 180, q2 = K2, q3 = K3 - 180, q4 = 90 - K4, q5 = 90 - K5 (joints 4 and 5 turn the other
way from KNI's angle). With these angles Table 1's forward kinematics is KNI's, in KNI's base frame
(``tests/test_joint_convention.py`` holds the two against each other). The joint limits are the
arm's encoder ranges in these angles; Table 1's ranges are only the datasheet's widths. The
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
    COUNTS_PER_DEG,
    as_real32,
    check_real32,
    kni_angle,
    kni_counts,
)
from katanad.kinematics.model import (
    LINKS,
    N_EFFECTS,
    N_JOINTS,
    N_PARAMETERS,
    FloatArray,
)

#: model angle = KNI_SIGN * KNI angle + KNI_ZERO_DEG, per joint 1..5.
KNI_SIGN: FloatArray = np.array([1.0, 1.0, 1.0, -1.0, -1.0])
KNI_ZERO_DEG: FloatArray = np.array([-180.0, 0.0, -180.0, 90.0, 90.0])
KNI_SIGN.setflags(write=False)
KNI_ZERO_DEG.setflags(write=False)


def model_of_kni(kni_deg: NDArray[np.generic] | Sequence[float]) -> FloatArray:
    """Model joint angles (deg) of KNI motor angles (deg)."""
    q: FloatArray = KNI_SIGN * np.asarray(kni_deg, dtype=float) + KNI_ZERO_DEG
    return q


def kni_of_model(q_deg: NDArray[np.generic] | Sequence[float]) -> FloatArray:
    """KNI motor angles (deg) of model joint angles (deg)."""
    k: FloatArray = KNI_SIGN * (np.asarray(q_deg, dtype=float) - KNI_ZERO_DEG)
    return k


def counts_to_model(counts: NDArray[np.generic] | Sequence[float]) -> FloatArray:
    """Model joint angles (deg) of a stock arm's encoder readings (counts, integer or physical
    fractional)."""
    return model_of_kni(kni_angle(counts))


def model_to_counts_exact(q_deg: NDArray[np.generic] | Sequence[float]) -> FloatArray:
    """A stock arm's encoder position (fractional counts) of model joint angles (deg)."""
    return kni_counts(kni_of_model(q_deg))


def model_to_counts(q_deg: NDArray[np.generic] | Sequence[float]) -> IntArray:
    """Nearest encoder counts of model joint angles (what a target position is sent as)."""
    return np.rint(model_to_counts_exact(q_deg)).astype(np.int64)


#: Signed encoder counts per model degree of a stock arm's joints.
COUNTS_PER_MODEL_DEG: FloatArray = COUNTS_PER_DEG * KNI_SIGN


def model_directions(count_directions: FloatArray) -> FloatArray:
    """The sign of a travel in model degrees, of its sign in encoder counts (per joint)."""
    out: FloatArray = np.asarray(count_directions, dtype=float) * np.sign(COUNTS_PER_MODEL_DEG)
    return out


def limits_of(ends_deg: FloatArray) -> FloatArray:
    """Joint limits (5, 2): rows joints, columns (lower, upper), of each joint's two range ends
    in model angles, in either order (``ends_deg`` (5, 2))."""
    ends = np.asarray(ends_deg, dtype=float)
    limits: FloatArray = np.stack([ends.min(axis=1), ends.max(axis=1)], axis=1)
    limits.setflags(write=False)
    return limits


#: The stock Katana 450's joint ranges in model angles (deg), (5, 2): its configuration's encoder
#: ranges, from the mechanical stop (angleOffset) over angleRange. What a pose list, a CSV or a
#: recording is checked against where no arm tells its own (an arm's are ``Arm.joint_limits_deg``).
STOCK_LIMITS_DEG: FloatArray = limits_of(
    model_of_kni(np.stack([ANGLE_OFFSET_DEG, ANGLE_OFFSET_DEG + ANGLE_RANGE_DEG], axis=1).T).T
)


def _soft_limits() -> IntArray:
    ends = model_to_counts_exact(STOCK_LIMITS_DEG.T).T  # (5, 2) counts at the two range ends
    return np.stack([np.floor(ends.min(axis=1)), np.ceil(ends.max(axis=1))], axis=1).astype(
        np.int64
    )


#: Software position limits (0x607D) per joint in counts, rows = joints, columns = (min, max):
#: the stock arm's encoder ranges, so the same counts are the same pose on either bus.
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
