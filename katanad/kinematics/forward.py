"""Forward kinematics and the analytic identification Jacobian, vectorised over configurations.

The general walk goes down the chain once per call, six links deep, each step an elementary
rotation or translation applied to all N configurations at once (rotations kept as three column
arrays, so an elementary rotation is four multiply-adds). It serves per-configuration parameters
and the Jacobian: the Jacobian column of a parameter is the motion that parameter's elementary
transform gives the tool point: ``u x (p - o)`` for a rotation about the unit axis ``u`` through
``o``, ``u`` for a translation along it. Orientation rows map the same elementary rotations
through the ZXZ Euler-rate matrix.

With one parameter set for all configurations, ``forward_kinematics`` instead multiplies the
per-model constant link transforms by the joint rotations (``katanad.kinematics.chain``): in
plain floats for one configuration, in blocked matrix products for many.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass
from typing import TypeVar

import numpy as np

from katanad.kinematics.chain import LinkTransforms, pose_many, pose_one
from katanad.kinematics.model import LINKS, N_JOINTS, N_PARAMETERS, NOMINAL, FloatArray, Link

DEG = np.pi / 180.0

#: A real value or an array of them: the scalar and the vectorised paths share code over it.
Real = TypeVar("Real", float, FloatArray)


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
    angles: FloatArray = np.stack([phi, theta, psi], axis=-1) / DEG
    return angles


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


def wrap_degrees(angle: Real) -> Real:
    """Angles (or angle differences) wrapped into [-180, 180)."""
    return (angle + 180.0) % 360.0 - 180.0


def _joint_rows(q_deg: FloatArray) -> FloatArray:
    q = np.atleast_2d(np.asarray(q_deg, dtype=float))
    if q.shape[-1] != N_JOINTS:
        raise ValueError(f"joint angles must have {N_JOINTS} columns, got shape {q.shape}")
    return q


def _prepare(q_deg: FloatArray, params: FloatArray) -> tuple[FloatArray, FloatArray]:
    q = _joint_rows(q_deg)
    p = np.asarray(params, dtype=float)
    if p.shape[-1] != N_PARAMETERS:
        raise ValueError(f"parameters must have {N_PARAMETERS} entries, got shape {p.shape}")
    if p.ndim == 2 and p.shape[0] != q.shape[0]:
        raise ValueError(f"per-configuration parameters {p.shape} do not match joints {q.shape}")
    return q, p


Step = tuple[int, bool, FloatArray, FloatArray]
#: The link frame as its x, y, z axes and its origin, each (N, 3).
Frame = tuple[FloatArray, FloatArray, FloatArray, FloatArray]
ParameterValue = Callable[[int], FloatArray | float]


def _walk(
    q_deg: FloatArray, params: FloatArray, record_axes: bool
) -> tuple[ToolPose, list[Step], list[FloatArray]]:
    """Walk the chain; returns the tool pose, the link frames' origins and, if asked, per
    elementary step (parameter index, is_rotation, unit axis, point on the axis)."""
    q, p = _prepare(q_deg, params)

    def value(index: int) -> FloatArray | float:
        # Shared parameters stay scalars (cheapest to broadcast); per-configuration ones are
        # a column (N, 1).
        return float(p[index]) if p.ndim == 1 else p[:, index : index + 1]

    frame = _base_frame(q.shape[0])
    steps: list[Step] | None = [] if record_axes else None
    origins: list[FloatArray] = []
    for link in LINKS:
        frame = _advance(frame, link, value, q[:, link.joint - 1 : link.joint], steps)
        origins.append(frame[3])
    x, y, z, origin = frame
    return ToolPose(origin, np.stack([x, y, z], axis=-1)), steps or [], origins


def _base_frame(n: int) -> Frame:
    # Separate arrays: the Jacobian keeps some axes of the walk alive, and only those.
    x, y, z = np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3))
    x[:, 0] = y[:, 1] = z[:, 2] = 1.0
    return x, y, z, np.zeros((n, 3))


def _advance(
    frame: Frame,
    link: Link,
    value: ParameterValue,
    joint_deg: FloatArray,
    steps: list[Step] | None,
) -> Frame:
    """Frame i-1 to frame i: Rx(alpha) [Ry(beta)] Tx(a) [Rz(q + theta)] [Tz(d)], recording each
    elementary step's axis in ``steps`` if given."""
    x, y, z, origin = frame
    # Rx(alpha_{i-1}): x is unchanged.
    if steps is not None:
        steps.append((link.alpha, True, x, origin))
    c, s = np.cos(value(link.alpha) * DEG), np.sin(value(link.alpha) * DEG)
    y, z = c * y + s * z, c * z - s * y
    if link.beta is not None:  # Ry(beta_{i-1}): y is unchanged.
        if steps is not None:
            steps.append((link.beta, True, y, origin))
        c, s = np.cos(value(link.beta) * DEG), np.sin(value(link.beta) * DEG)
        x, z = c * x - s * z, s * x + c * z
    if steps is not None:  # Tx(a_{i-1})
        steps.append((link.a, False, x, origin))
    origin = origin + value(link.a) * x
    if link.theta is not None:  # Rz(q_i + theta_i offset): z is unchanged.
        if steps is not None:
            steps.append((link.theta, True, z, origin))
        angle = (joint_deg + value(link.theta)) * DEG
        c, s = np.cos(angle), np.sin(angle)
        x, y = c * x + s * y, c * y - s * x
    if link.d is not None:  # Tz(d_i)
        if steps is not None:
            steps.append((link.d, False, z, origin))
        origin = origin + value(link.d) * z
    return x, y, z, origin


def forward_kinematics(q_deg: FloatArray, params: FloatArray = NOMINAL) -> ToolPose:
    """Tool pose for each row of ``q_deg`` (N, 5 joint angles in degrees).

    ``params`` is one parameter vector (23,) shared by all configurations, or one per
    configuration (N, 23), which lets per-pose identification run for all poses at once.
    A shared vector takes the constant-link-transform paths, one configuration in scalar Python.
    """
    p = np.asarray(params, dtype=float)
    if p.ndim != 1:
        pose, _, _ = _walk(q_deg, p, record_axes=False)
        return pose
    links = link_transforms(p)
    q = np.asarray(q_deg, dtype=float)
    if q.shape in _ONE_CONFIGURATION:
        try:
            matrix = np.array(pose_one(q.ravel().tolist(), links)).reshape(1, 3, 4)
        except ValueError:
            pass  # an infinite angle (math refuses its cosine): the batch path gives NaN
        else:
            return ToolPose(matrix[:, :, 3], matrix[:, :, :3])
    position, rotation = pose_many(_joint_rows(q), links)
    return ToolPose(position, rotation)


_ONE_CONFIGURATION = ((N_JOINTS,), (1, N_JOINTS))


def link_transforms(params: FloatArray) -> LinkTransforms:
    """The constant link transforms of one parameter vector (23,), cached per distinct vector."""
    p = np.asarray(params, dtype=float)
    if p.shape != (N_PARAMETERS,):
        raise ValueError(f"parameters must have {N_PARAMETERS} entries, got shape {p.shape}")
    return _link_transforms(p.tobytes())


@functools.lru_cache(maxsize=16)
def _link_transforms(key: bytes) -> LinkTransforms:
    # All six K_i in one vectorised step of the general walk: each link as a row of a link with
    # every elementary step, Rx Ry Tx Rz Tz, and zero (the identity) for a step it lacks. The
    # joint angle is 0, so theta_i is in K_i; T_i(q) = K_i Rz(q) because the only step after
    # the joint's rotation, Tz(d_i), is along its axis and so commutes with it.
    params = np.frombuffer(key)
    values = np.where(_STEP_PARAMETERS >= 0, params[_STEP_PARAMETERS], 0.0)
    x, y, z, origin = _advance(
        _base_frame(len(LINKS)),
        _EVERY_STEP,
        lambda index: values[:, index : index + 1],
        np.zeros((len(LINKS), 1)),
        None,
    )
    return LinkTransforms.from_matrices(np.stack([x, y, z, origin], axis=-1))


#: A link with all five elementary steps, its "parameter indices" the columns of
#: ``_STEP_PARAMETERS``: per link, the parameter of each step (-1 where the link lacks it).
_EVERY_STEP = Link(joint=1, alpha=0, a=2, theta=3, d=4, beta=1)
_STEP_PARAMETERS = np.array(
    [
        [-1 if i is None else i for i in (link.alpha, link.beta, link.a, link.theta, link.d)]
        for link in LINKS
    ]
)


def frame_origins(q_deg: FloatArray, params: FloatArray = NOMINAL) -> FloatArray:
    """Origins of link frames 1..6 (N, 6, 3) in mm: where the arm's body is, for clearance."""
    _, _, origins = _walk(q_deg, params, record_axes=False)
    return np.stack(origins, axis=1)


def link_frames(q_deg: FloatArray, params: FloatArray = NOMINAL) -> FloatArray:
    """Frames of links 1..6 (N, 6, 3, 4) as ``[R | origin]`` in the base frame, mm.

    Frame i is the frame after link i's transform, as the walk computes it: for i = 1..5 joint
    i turns about frame i's z axis (``R[:, i-1, :, 2]``) through its origin, and frame 6 is the
    tool frame, its origin the tool point. ``params`` is one vector (23,) or one per
    configuration (N, 23), as for ``forward_kinematics``.
    """
    q, p = _prepare(q_deg, params)

    def value(index: int) -> FloatArray | float:
        return float(p[index]) if p.ndim == 1 else p[:, index : index + 1]

    frame = _base_frame(q.shape[0])
    frames: list[FloatArray] = []
    for link in LINKS:
        frame = _advance(frame, link, value, q[:, link.joint - 1 : link.joint], None)
        frames.append(np.stack(frame, axis=-1))  # columns x, y, z, origin: (N, 3, 4)
    return np.stack(frames, axis=1)


def linearise(
    q_deg: FloatArray, params: FloatArray = NOMINAL, orientation: bool = False
) -> Linearisation:
    """Tool pose and the analytic Jacobian d(pose)/d(parameters) at each configuration."""
    pose, steps, _ = _walk(q_deg, params, record_axes=True)
    n = pose.position.shape[0]
    rows = 6 if orientation else 3
    jac = np.zeros((n, rows, N_PARAMETERS))
    omega = np.zeros((n, 3, N_PARAMETERS))
    # All steps' columns at once (axes and origins stacked (N, 3, k)): a rotation about axis u
    # through o moves the tool point p by u x (p - o) per radian, a translation along u by u.
    turns = [step for step in steps if step[1]]
    slides = [step for step in steps if not step[1]]
    index = [step[0] for step in turns]
    u = np.stack([step[2] for step in turns], axis=-1)
    r = pose.position[:, :, None] - np.stack([step[3] for step in turns], axis=-1)
    jac[:, 0, index] = (u[:, 1] * r[:, 2] - u[:, 2] * r[:, 1]) * DEG
    jac[:, 1, index] = (u[:, 2] * r[:, 0] - u[:, 0] * r[:, 2]) * DEG
    jac[:, 2, index] = (u[:, 0] * r[:, 1] - u[:, 1] * r[:, 0]) * DEG
    omega[:, :, index] = u * DEG
    jac[:, :3, [step[0] for step in slides]] = np.stack([step[2] for step in slides], axis=-1)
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
