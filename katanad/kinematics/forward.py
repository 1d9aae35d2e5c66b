"""Forward kinematics and the analytic identification Jacobian, vectorised over configurations.

The chain is walked once per call, six links deep, each step an elementary rotation or
translation applied to all N configurations at once (rotations kept as three column arrays, so an
elementary rotation is four multiply-adds). The Jacobian column of a parameter is the motion that
parameter's elementary transform gives the tool point: ``u x (p - o)`` for a rotation about the
unit axis ``u`` through ``o``, ``u`` for a translation along it. Orientation rows map the same
elementary rotations through the ZXZ Euler-rate matrix.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from katanad.kinematics.model import LINKS, N_JOINTS, N_PARAMETERS, NOMINAL, FloatArray

DEG = np.pi / 180.0


@dataclass(frozen=True)
class ToolPose:
    """Tool poses of N configurations: positions (N, 3) in mm and rotations (N, 3, 3)."""

    position: FloatArray
    rotation: FloatArray

    def euler_zxz(self) -> FloatArray:
        """Orientation as ZXZ Euler angles (phi, theta, psi) in degrees, shape (N, 3)."""
        return euler_zxz(self.rotation)


@dataclass(frozen=True)
class Linearisation:
    """Tool pose and its derivative with respect to all 23 parameters at N configurations.

    ``jacobian`` has shape (N, 3, 23) for position only (mm per parameter unit) or (N, 6, 23)
    with the ZXZ orientation rows (degrees per parameter unit) appended.
    """

    pose: ToolPose
    jacobian: FloatArray


def euler_zxz(rotation: FloatArray) -> FloatArray:
    """ZXZ Euler angles in degrees of rotation matrices ``R = Rz(phi) Rx(theta) Rz(psi)``."""
    r = np.asarray(rotation)
    phi = np.arctan2(r[..., 0, 2], -r[..., 1, 2])
    theta = np.arccos(np.clip(r[..., 2, 2], -1.0, 1.0))
    psi = np.arctan2(r[..., 2, 0], r[..., 2, 1])
    return np.stack([phi, theta, psi], axis=-1) / DEG


def zxz_matrix(angles_deg: FloatArray) -> FloatArray:
    """Rotation matrices ``Rz(phi) Rx(theta) Rz(psi)`` of ZXZ angles (..., 3) in degrees."""
    phi, theta, psi = np.moveaxis(np.asarray(angles_deg, dtype=float) * DEG, -1, 0)
    cf, sf, ct, st, cp, sp = (
        np.cos(phi),
        np.sin(phi),
        np.cos(theta),
        np.sin(theta),
        np.cos(psi),
        np.sin(psi),
    )
    rows = [
        [cf * cp - sf * ct * sp, -cf * sp - sf * ct * cp, sf * st],
        [sf * cp + cf * ct * sp, -sf * sp + cf * ct * cp, -cf * st],
        [st * sp, st * cp, ct],
    ]
    return np.stack([np.stack(r, axis=-1) for r in rows], axis=-2)


def rotation_angle(a: FloatArray, b: FloatArray) -> FloatArray:
    """Angle in degrees of the rotation between matrices ``a`` and ``b`` (well defined where
    Euler-angle differences are not, near theta = 0)."""
    cosine = (np.trace(np.swapaxes(a, -1, -2) @ b, axis1=-2, axis2=-1) - 1.0) / 2.0
    angle: FloatArray = np.degrees(np.arccos(np.clip(cosine, -1.0, 1.0)))
    return angle


def wrap_degrees(angle: FloatArray) -> FloatArray:
    """Angles (or angle differences) wrapped into [-180, 180)."""
    wrapped: FloatArray = (np.asarray(angle) + 180.0) % 360.0 - 180.0
    return wrapped


def _prepare(q_deg: FloatArray, params: FloatArray) -> tuple[FloatArray, FloatArray]:
    q = np.atleast_2d(np.asarray(q_deg, dtype=float))
    if q.shape[-1] != N_JOINTS:
        raise ValueError(f"joint angles must have {N_JOINTS} columns, got shape {q.shape}")
    p = np.asarray(params, dtype=float)
    if p.shape[-1] != N_PARAMETERS:
        raise ValueError(f"parameters must have {N_PARAMETERS} entries, got shape {p.shape}")
    if p.ndim == 2 and p.shape[0] != q.shape[0]:
        raise ValueError(f"per-configuration parameters {p.shape} do not match joints {q.shape}")
    return q, p


Step = tuple[int, bool, FloatArray, FloatArray]


def _walk(
    q_deg: FloatArray, params: FloatArray, record_axes: bool
) -> tuple[ToolPose, list[Step], list[FloatArray]]:
    """Walk the chain; returns the tool pose, the link frames' origins and, if asked, per
    elementary step (parameter index, is_rotation, unit axis, point on the axis)."""
    q, p = _prepare(q_deg, params)
    n = q.shape[0]

    def value(index: int) -> FloatArray | float:
        # Shared parameters stay scalars (cheapest to broadcast); per-configuration ones are
        # a column (N, 1).
        return float(p[index]) if p.ndim == 1 else p[:, index : index + 1]

    x = np.tile([1.0, 0.0, 0.0], (n, 1))
    y = np.tile([0.0, 1.0, 0.0], (n, 1))
    z = np.tile([0.0, 0.0, 1.0], (n, 1))
    origin = np.zeros((n, 3))
    steps: list[Step] = []
    origins: list[FloatArray] = []

    for link in LINKS:
        # Rx(alpha_{i-1}): x is unchanged.
        if record_axes:
            steps.append((link.alpha, True, x, origin))
        c, s = np.cos(value(link.alpha) * DEG), np.sin(value(link.alpha) * DEG)
        y, z = c * y + s * z, c * z - s * y
        if link.beta is not None:  # Ry(beta_{i-1}): y is unchanged.
            if record_axes:
                steps.append((link.beta, True, y, origin))
            c, s = np.cos(value(link.beta) * DEG), np.sin(value(link.beta) * DEG)
            x, z = c * x - s * z, s * x + c * z
        if record_axes:  # Tx(a_{i-1})
            steps.append((link.a, False, x, origin))
        origin = origin + value(link.a) * x
        if link.theta is not None:  # Rz(q_i + theta_i offset): z is unchanged.
            if record_axes:
                steps.append((link.theta, True, z, origin))
            angle = (q[:, link.joint - 1 : link.joint] + value(link.theta)) * DEG
            c, s = np.cos(angle), np.sin(angle)
            x, y = c * x + s * y, c * y - s * x
        if link.d is not None:  # Tz(d_i)
            if record_axes:
                steps.append((link.d, False, z, origin))
            origin = origin + value(link.d) * z
        origins.append(origin)

    return ToolPose(origin, np.stack([x, y, z], axis=-1)), steps, origins


def forward_kinematics(q_deg: FloatArray, params: FloatArray = NOMINAL) -> ToolPose:
    """Tool pose for each row of ``q_deg`` (N, 5 joint angles in degrees).

    ``params`` is one parameter vector (23,) shared by all configurations, or one per
    configuration (N, 23), which lets per-pose identification run for all poses at once.
    """
    pose, _, _ = _walk(q_deg, params, record_axes=False)
    return pose


def frame_origins(q_deg: FloatArray, params: FloatArray = NOMINAL) -> FloatArray:
    """Origins of link frames 1..6 (N, 6, 3) in mm: where the arm's body is, for clearance."""
    _, _, origins = _walk(q_deg, params, record_axes=False)
    return np.stack(origins, axis=1)


def linearise(
    q_deg: FloatArray, params: FloatArray = NOMINAL, orientation: bool = False
) -> Linearisation:
    """Tool pose and the analytic Jacobian d(pose)/d(parameters) at each configuration."""
    pose, steps, _ = _walk(q_deg, params, record_axes=True)
    n = pose.position.shape[0]
    rows = 6 if orientation else 3
    jac = np.zeros((n, rows, N_PARAMETERS))
    omega = np.zeros((n, 3, N_PARAMETERS))
    for index, is_rotation, axis, origin in steps:
        if is_rotation:
            jac[:, :3, index] = np.cross(axis, pose.position - origin) * DEG
            omega[:, :, index] = axis * DEG
        else:
            jac[:, :3, index] = axis
    if orientation:
        jac[:, 3:, :] = _euler_rates(pose.rotation, omega)
    return Linearisation(pose, jac)


def _euler_rates(rotation: FloatArray, omega: FloatArray) -> FloatArray:
    """ZXZ Euler-angle rates (degrees) of angular velocities ``omega`` (N, 3, k) in rad.

    ``omega = dphi * ez + dtheta * Rz(phi) ex + dpsi * R ez``; solved per configuration. The map
    is singular where theta = 0 or 180 deg (gimbal lock), as ZXZ angles themselves are.
    """
    angles = euler_zxz(rotation) * DEG
    phi = angles[:, 0]
    basis = np.zeros((rotation.shape[0], 3, 3))
    basis[:, 2, 0] = 1.0
    basis[:, 0, 1] = np.cos(phi)
    basis[:, 1, 1] = np.sin(phi)
    basis[:, :, 2] = rotation[:, :, 2]
    rates = np.linalg.solve(basis, omega) / DEG
    return np.asarray(rates, dtype=np.float64)
