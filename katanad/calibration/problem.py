"""The identification problem: measurements, and the model extended by the base transform.

The unknowns are a vector of 29: the 23 kinematic parameters followed by six of a residual
tracker-to-base transform (``base_x base_y base_z`` in mm, ``base_rx base_ry base_rz`` a rotation
vector in degrees). A measured tool position is modelled as ``R(base_r) p_model + base_t``; with
a surveyed base the six stay zero and are simply not candidates.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from katanad.kinematics.forward import DEG, forward_kinematics, linearise
from katanad.kinematics.model import N_PARAMETERS, PARAMETER_NAMES, FloatArray

BASE_NAMES: tuple[str, ...] = ("base_x", "base_y", "base_z", "base_rx", "base_ry", "base_rz")
EXTENDED_NAMES: tuple[str, ...] = PARAMETER_NAMES + BASE_NAMES
N_EXTENDED = len(EXTENDED_NAMES)


@dataclass(frozen=True)
class Measurements:
    """One row per pose: encoder joint angles (deg), measured tool position (mm, base frame)."""

    q_deg: FloatArray  # (N, 5)
    position_mm: FloatArray  # (N, 3)
    orientation_deg: FloatArray | None = None  # (N, 3) ZXZ, when the tracker gives it
    pose_id: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        n = self.q_deg.shape[0]
        if not self.pose_id:
            object.__setattr__(self, "pose_id", tuple(str(i) for i in range(n)))
        if self.position_mm.shape != (n, 3) or len(self.pose_id) != n:
            raise ValueError("measurements: joint, position and id rows differ in number")
        if self.orientation_deg is not None and self.orientation_deg.shape != (n, 3):
            raise ValueError("measurements: orientation rows differ in number")

    def __len__(self) -> int:
        return int(self.q_deg.shape[0])

    def subset(self, rows: NDArray[np.bool_] | NDArray[np.intp]) -> Measurements:
        ids = np.asarray(self.pose_id, dtype=object)[rows]
        orientation = None if self.orientation_deg is None else self.orientation_deg[rows]
        return Measurements(self.q_deg[rows], self.position_mm[rows], orientation, tuple(ids))


def extend(params: FloatArray, base: FloatArray | None = None) -> FloatArray:
    """The 29-vector from 23 kinematic parameters and an optional base transform."""
    return np.concatenate([params, np.zeros(6) if base is None else base], axis=-1)


def rotation_vector_matrix(r_deg: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Rotation matrices of rotation vectors (..., 3) in degrees, and their left Jacobians."""
    r = np.asarray(r_deg, dtype=float) * DEG
    angle = np.linalg.norm(r, axis=-1)[..., None, None]
    k = np.zeros((*r.shape[:-1], 3, 3))
    k[..., 0, 1], k[..., 0, 2], k[..., 1, 2] = -r[..., 2], r[..., 1], -r[..., 0]
    k = k - np.swapaxes(k, -1, -2)
    small = angle < 1e-8
    safe = np.where(small, 1.0, angle)
    a = np.where(small, 1.0, np.sin(safe) / safe)
    b = np.where(small, 0.5, (1 - np.cos(safe)) / safe**2)
    c = np.where(small, 1.0 / 6.0, (safe - np.sin(safe)) / safe**3)
    eye = np.broadcast_to(np.eye(3), k.shape)
    k2 = k @ k
    return eye + a * k + b * k2, eye + b * k + c * k2


def predict(q_deg: FloatArray, x: FloatArray) -> FloatArray:
    """Modelled measured positions (N, 3) for the 29-vector ``x`` (shared or one per pose)."""
    p = forward_kinematics(q_deg, x[..., :N_PARAMETERS]).position
    rotation, _ = rotation_vector_matrix(x[..., N_PARAMETERS + 3 :])
    moved: FloatArray = (
        np.einsum("...ij,...j->...i", rotation, p) + x[..., N_PARAMETERS : N_PARAMETERS + 3]
    )
    return moved


def linearise_extended(q_deg: FloatArray, x: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Modelled positions (N, 3) and their Jacobian (N, 3, 29) with respect to ``x``."""
    lin = linearise(q_deg, x[..., :N_PARAMETERS])
    p = lin.pose.position
    rotation, left = rotation_vector_matrix(x[..., N_PARAMETERS + 3 :])
    rotation = np.broadcast_to(rotation, (p.shape[0], 3, 3))
    rp = np.einsum("nij,nj->ni", rotation, p)
    jac = np.empty((p.shape[0], 3, N_EXTENDED))
    jac[:, :, :N_PARAMETERS] = rotation @ lin.jacobian
    jac[:, :, N_PARAMETERS : N_PARAMETERS + 3] = np.eye(3)
    skew = np.zeros((p.shape[0], 3, 3))
    skew[:, 0, 1], skew[:, 0, 2], skew[:, 1, 2] = -rp[:, 2], rp[:, 1], -rp[:, 0]
    skew = skew - np.swapaxes(skew, 1, 2)
    jac[:, :, N_PARAMETERS + 3 :] = -skew @ left * DEG
    return rp + x[..., N_PARAMETERS : N_PARAMETERS + 3], jac


def residuals(data: Measurements, x: FloatArray) -> FloatArray:
    """Measured minus modelled positions (N, 3)."""
    error: FloatArray = data.position_mm - predict(data.q_deg, x)
    return error
