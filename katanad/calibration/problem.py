"""The identification problem: measurements, and the model extended by the base transform and
the joints' non-geometric effects.

The unknowns are a vector of 39: the 23 kinematic parameters, six of a residual tracker-to-base
transform (``base_x base_y base_z`` in mm, ``base_rx base_ry base_rz`` a rotation vector in
degrees), and ten of the joints beyond geometry: ``compliance1..5`` (deg per N·m) and
``backlash1..5`` (deg, the full play). A measured tool position is modelled as
``R(base_r) p_model(q') + base_t`` at the joint angles ``q' = q + compliance * torque -
backlash / 2 * approach``: each joint gives way to the gravity torque on it, and stands half its
play short of where its last travel was heading (``JointEffects`` carries the torques and the
approach directions of each pose). Parameters that are not candidates stay zero, so a purely
geometric calibration is the same problem it always was.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from katanad.kinematics.forward import DEG, ToolPose, forward_kinematics, linearise
from katanad.kinematics.gravity import Loads, gravity_torques
from katanad.kinematics.model import (
    EFFECT_NAMES,
    INDEX,
    N_JOINTS,
    N_PARAMETERS,
    PARAMETER_NAMES,
    FloatArray,
)

BASE_NAMES: tuple[str, ...] = ("base_x", "base_y", "base_z", "base_rx", "base_ry", "base_rz")
EXTENDED_NAMES: tuple[str, ...] = PARAMETER_NAMES + BASE_NAMES + EFFECT_NAMES
N_EXTENDED = len(EXTENDED_NAMES)
_BASE = slice(N_PARAMETERS, N_PARAMETERS + len(BASE_NAMES))
_COMPLIANCE = slice(_BASE.stop, _BASE.stop + N_JOINTS)
_BACKLASH = slice(_COMPLIANCE.stop, _COMPLIANCE.stop + N_JOINTS)
_THETAS = np.array([INDEX[f"theta{j}"] for j in range(1, N_JOINTS + 1)])


@dataclass(frozen=True)
class JointEffects:
    """Per pose what the non-geometric model needs: the gravity torque on each joint (N·m, at
    the measured angles, ``katanad.kinematics.gravity``) and the direction each joint last
    travelled in to get there (+1, -1; 0 where unknown)."""

    torque_nm: FloatArray  # (N, 5)
    approach: FloatArray  # (N, 5)

    def subset(self, rows: NDArray[np.bool_] | NDArray[np.intp]) -> JointEffects:
        return JointEffects(self.torque_nm[rows], self.approach[rows])

    def offsets_deg(self, x: FloatArray) -> FloatArray:
        """The joint-angle corrections (N, 5) the vector ``x`` (shared or one per pose) makes."""
        compliance, backlash = x[..., _COMPLIANCE], x[..., _BACKLASH]
        offsets: FloatArray = compliance * self.torque_nm - 0.5 * backlash * self.approach
        return offsets


@dataclass(frozen=True)
class Measurements:
    """One row per pose: encoder joint angles (deg), measured tool position (mm, base frame)."""

    q_deg: FloatArray  # (N, 5)
    position_mm: FloatArray  # (N, 3)
    orientation_deg: FloatArray | None = None  # (N, 3) ZXZ, when the tracker gives it
    pose_id: tuple[str, ...] = ()
    effects: JointEffects | None = None  # torques and approach directions, when known

    def __post_init__(self) -> None:
        n = self.q_deg.shape[0]
        if not self.pose_id:
            object.__setattr__(self, "pose_id", tuple(str(i) for i in range(n)))
        if self.position_mm.shape != (n, 3) or len(self.pose_id) != n:
            raise ValueError("measurements: joint, position and id rows differ in number")
        if self.orientation_deg is not None and self.orientation_deg.shape != (n, 3):
            raise ValueError("measurements: orientation rows differ in number")
        if self.effects is not None and self.effects.torque_nm.shape != (n, N_JOINTS):
            raise ValueError("measurements: joint-effect rows differ in number")

    def __len__(self) -> int:
        return int(self.q_deg.shape[0])

    def subset(self, rows: NDArray[np.bool_] | NDArray[np.intp]) -> Measurements:
        ids = np.asarray(self.pose_id, dtype=object)[rows]
        orientation = None if self.orientation_deg is None else self.orientation_deg[rows]
        effects = None if self.effects is None else self.effects.subset(rows)
        return Measurements(
            self.q_deg[rows], self.position_mm[rows], orientation, tuple(ids), effects
        )

    def joint_angles(self, x: FloatArray) -> FloatArray:
        """The joint angles (N, 5) the model ``x`` says the arm really stood at."""
        return effective_joints(self.q_deg, x, self.effects)


@dataclass(frozen=True)
class JointEffectModel:
    """Identified joint effects to command an arm through: each joint's compliance (5,) in deg
    per N·m and backlash (5,) in deg, and what gravity pulls on."""

    compliance: FloatArray
    backlash: FloatArray
    loads: Loads

    @classmethod
    def stored(cls, effects: FloatArray, loads: Loads) -> JointEffectModel:
        """The joint effects (10,) of a model (``katanad.kinematics.model.EFFECT_NAMES``)."""
        return cls(np.array(effects[:N_JOINTS]), np.array(effects[N_JOINTS:]), loads)

    def largest_correction_deg(self, q_deg: FloatArray, params: FloatArray) -> FloatArray:
        """A bound (N, 5) on how far, either way, ``motor_angles`` moves each joint of ``q_deg``
        from where it is wanted, whichever direction it arrives from: the sag at ``q_deg`` with
        a tenth to spare and a thousandth of a degree more (the torque at the motor angles
        differs from that at ``q_deg`` by a hair), plus half the play."""
        torque = gravity_torques(np.atleast_2d(q_deg), params, self.loads)
        sag = np.abs(self.compliance * torque)
        bound: FloatArray = 1.1 * sag + 1e-3 + 0.5 * np.abs(self.backlash)
        return bound

    def motor_angles(
        self, q_deg: FloatArray, params: FloatArray, approach: FloatArray, iterations: int = 4
    ) -> FloatArray:
        """The motor angles (N, 5) that put the joints at ``q_deg`` (N, 5), arriving in the
        directions ``approach`` (N, 5): the inverse of ``effective_joints``, q_motor = q -
        compliance * torque(q_motor) + backlash / 2 * approach, by fixed-point iteration (the
        torque changes by a hundredth of a degree's worth: a few steps converge to 1e-9 deg)."""
        q: FloatArray = np.atleast_2d(np.asarray(q_deg, dtype=float))
        play = 0.5 * self.backlash * np.asarray(approach, dtype=float)
        motor: FloatArray = q + play
        for _ in range(iterations):
            motor = q - self.compliance * gravity_torques(motor, params, self.loads) + play
        return motor


def extend(
    params: FloatArray, base: FloatArray | None = None, effects: FloatArray | None = None
) -> FloatArray:
    """The full vector from 23 kinematic parameters, an optional base transform (6) and joint
    effects (10: compliances, then backlashes); what is not given is zero."""
    return np.concatenate(
        [
            params,
            np.zeros(len(BASE_NAMES)) if base is None else base,
            np.zeros(len(EFFECT_NAMES)) if effects is None else effects,
        ],
        axis=-1,
    )


def effective_joints(q_deg: FloatArray, x: FloatArray, effects: JointEffects | None) -> FloatArray:
    """``q_deg`` corrected by the joint effects ``x`` models (unchanged without effects)."""
    if effects is None:
        return q_deg
    q: FloatArray = q_deg + effects.offsets_deg(x)
    return q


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


def predict(q_deg: FloatArray, x: FloatArray, effects: JointEffects | None = None) -> ToolPose:
    """Modelled measured tool poses (N) for the vector ``x`` (shared or one per pose): the
    model's tool poses moved by its base transform into the tracker's robot frame."""
    q = effective_joints(q_deg, x, effects)
    pose = forward_kinematics(q, x[..., :N_PARAMETERS])
    rotation, _ = rotation_vector_matrix(x[..., N_PARAMETERS + 3 : _BASE.stop])
    position = (
        np.einsum("...ij,...j->...i", rotation, pose.position)
        + x[..., N_PARAMETERS : N_PARAMETERS + 3]
    )
    return ToolPose(position, rotation @ pose.rotation)


def linearise_extended(
    q_deg: FloatArray, x: FloatArray, effects: JointEffects | None = None
) -> tuple[FloatArray, FloatArray]:
    """Modelled positions (N, 3) and their Jacobian (N, 3, 39) with respect to ``x``.

    A joint effect moves the tool as its joint's zero offset does, scaled per pose: the
    compliance column is theta_j's times the torque, the backlash column theta_j's times minus
    half the approach direction (the torque is data: its change with the parameters is second
    order)."""
    lin = linearise(effective_joints(q_deg, x, effects), x[..., :N_PARAMETERS])
    p = lin.pose.position
    rotation, left = rotation_vector_matrix(x[..., N_PARAMETERS + 3 : _BASE.stop])
    rotation = np.broadcast_to(rotation, (p.shape[0], 3, 3))
    rp = np.einsum("nij,nj->ni", rotation, p)
    jac = np.empty((p.shape[0], 3, N_EXTENDED))
    jac[:, :, :N_PARAMETERS] = rotation @ lin.jacobian
    jac[:, :, N_PARAMETERS : N_PARAMETERS + 3] = np.eye(3)
    skew = np.zeros((p.shape[0], 3, 3))
    skew[:, 0, 1], skew[:, 0, 2], skew[:, 1, 2] = -rp[:, 2], rp[:, 1], -rp[:, 0]
    skew = skew - np.swapaxes(skew, 1, 2)
    jac[:, :, N_PARAMETERS + 3 : _BASE.stop] = -skew @ left * DEG
    theta = jac[:, :, _THETAS]  # (N, 3, 5): the tool's motion per degree of each joint
    if effects is None:
        jac[:, :, _BASE.stop :] = 0.0
    else:
        jac[:, :, _COMPLIANCE] = theta * effects.torque_nm[:, None, :]
        jac[:, :, _BACKLASH] = theta * (-0.5 * effects.approach[:, None, :])
    return rp + x[..., N_PARAMETERS : N_PARAMETERS + 3], jac


def residuals(data: Measurements, x: FloatArray) -> FloatArray:
    """Measured minus modelled positions (N, 3)."""
    error: FloatArray = data.position_mm - predict(data.q_deg, x, data.effects).position
    return error
