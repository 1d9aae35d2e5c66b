"""Position-only inverse kinematics of the 5-DOF Katana 450.

A tool position fixes three of the five joints; the other two are free choices the caller makes:
the wrist **pitch** ``q2 + q3 + q4`` (the angle of the wrist-roll axis in the arm's plane) and
the wrist **roll** ``q5``. With both fixed, the tool offset from joint 4 is a known vector, so
joint 1 follows from the horizontal distance and joints 2 and 3 from a planar two-link problem.
That closed form is exact for the nominal model; for any other parameter set (a calibrated arm)
it seeds a few Newton steps on the full model, holding pitch and roll.

One target takes a scalar path (Python floats, the FK of ``katanad.kinematics.chain`` with its
joint frames, a 3x3 solve by Cramer's rule); many take the vectorised one. Both run the same
closed form, branch choice and Newton step, written once over ``_Ops``: numpy's functions for
arrays, ``math``'s for floats.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Generic

import numpy as np
from numpy.typing import NDArray

from katanad.kinematics.chain import JointFrame, pose_one
from katanad.kinematics.forward import DEG, Real, linearise, link_transforms
from katanad.kinematics.model import INDEX, NOMINAL, FloatArray

_L2 = float(NOMINAL[INDEX["a2"]])
_L3 = float(NOMINAL[INDEX["a3"]])
_D5 = float(NOMINAL[INDEX["d5"]])
_D6 = float(NOMINAL[INDEX["d6"]])
_SEED_REACH = 1.01
_SEED_SLACK_MM = 1.0
_STRETCHED = 1.0 - 1e-6
_JOINT_COLUMNS = [INDEX["theta1"], INDEX["theta2"], INDEX["theta3"], INDEX["theta4"]]
#: A reduced Jacobian this close to singular (|det| relative to the product of its column
#: lengths) is left to the pseudo-inverse, as the vectorised path does for every target.
_SINGULAR = 1e-12

Vector = tuple[Real, Real, Real]
Joints = tuple[Real, Real, Real, Real, Real]
Condition = bool | NDArray[np.bool_]


@dataclass(frozen=True)
class _Ranges:
    """The joint limits as the IK steps use them, in Python floats (the scalar path's speed)."""

    lower: tuple[float, ...]
    upper: tuple[float, ...]
    middle: tuple[float, ...]
    half: tuple[float, ...]

    def into_range(self, joint: int, angle: Real) -> Real:
        """The turn of ``angle`` (deg) that lies in [lower, lower + 360) of ``joint`` (0-4):
        inside its range if any turn is (a Katana joint's range spans less than a turn)."""
        lower = self.lower[joint]
        return lower + (angle - lower) % 360.0


@functools.lru_cache(maxsize=16)
def _ranges_of(key: bytes) -> _Ranges:
    limits = np.frombuffer(key).reshape(5, 2)
    lower = tuple(float(v) for v in limits[:, 0])
    upper = tuple(float(v) for v in limits[:, 1])
    return _Ranges(
        lower,
        upper,
        tuple((lo + hi) / 2 for lo, hi in zip(lower, upper, strict=True)),
        tuple((hi - lo) / 2 for lo, hi in zip(lower, upper, strict=True)),
    )


def _ranges(limits_deg: FloatArray) -> _Ranges:
    limits = np.ascontiguousarray(limits_deg, dtype=float)
    if limits.shape != (5, 2):
        raise ValueError(f"joint limits are (lower, upper) of 5 joints, got shape {limits.shape}")
    return _ranges_of(limits.tobytes())


@dataclass(frozen=True)
class IKResult:
    """Joint angles (N, 5, degrees), which targets were solved within limits, residual in mm."""

    q: FloatArray
    ok: NDArray[np.bool_]
    residual_mm: FloatArray


@dataclass(frozen=True)
class _Ops(Generic[Real]):
    """The functions the shared IK steps need, for arrays (numpy) or for floats (math).

    Every one propagates NaN, which marks a branch with no solution.
    """

    sin: Callable[[Real], Real]
    cos: Callable[[Real], Real]
    sqrt: Callable[[Real], Real]
    arccos: Callable[[Real], Real]
    arctan2: Callable[[Real, Real], Real]
    maximum: Callable[[Real, float], Real]
    clip: Callable[[Real, float, float], Real]
    where: Callable[[Condition, Real, float], Real]
    solve3: Callable[[Vector[Real], Vector[Real], Vector[Real], Vector[Real]], Vector[Real]]


def _solve3_arrays(
    b1: Vector[FloatArray], b2: Vector[FloatArray], b3: Vector[FloatArray], rhs: Vector[FloatArray]
) -> Vector[FloatArray]:
    # The pseudo-inverse keeps a singular configuration (stretched arm) from blowing up.
    basis = np.stack([np.stack(b, axis=-1) for b in (b1, b2, b3)], axis=-1)
    x = (np.linalg.pinv(basis) @ np.stack(rhs, axis=-1)[..., None])[..., 0]
    return x[:, 0], x[:, 1], x[:, 2]


def _solve3_floats(
    b1: Vector[float], b2: Vector[float], b3: Vector[float], rhs: Vector[float]
) -> Vector[float]:
    # Cramer's rule: x_i = det(basis with column i replaced by rhs) / det(basis).
    det = _triple(b1, b2, b3)
    size = math.hypot(*b1) * math.hypot(*b2) * math.hypot(*b3)
    if not abs(det) > _SINGULAR * size:
        matrix = np.array([b1, b2, b3]).T
        x = np.linalg.pinv(matrix) @ np.array(rhs)
        return float(x[0]), float(x[1]), float(x[2])
    return _triple(rhs, b2, b3) / det, _triple(b1, rhs, b3) / det, _triple(b1, b2, rhs) / det


def _triple(a: Vector[float], b: Vector[float], c: Vector[float]) -> float:
    """The determinant of the columns a, b, c: a . (b x c)."""
    return (
        a[0] * (b[1] * c[2] - b[2] * c[1])
        + a[1] * (b[2] * c[0] - b[0] * c[2])
        + a[2] * (b[0] * c[1] - b[1] * c[0])
    )


_ARRAYS: _Ops[FloatArray] = _Ops(
    np.sin, np.cos, np.sqrt, np.arccos, np.arctan2, np.maximum, np.clip, np.where, _solve3_arrays
)
_FLOATS: _Ops[float] = _Ops(
    math.sin,
    math.cos,
    math.sqrt,
    math.acos,
    math.atan2,
    max,  # max(nan, 0.0) is nan: the first argument wins unless the second is larger
    lambda x, lo, hi: min(max(x, lo), hi),
    lambda condition, yes, no: yes if condition else no,
    _solve3_floats,
)


def _closed_form(
    target: Vector[Real], pitch: Real, roll: Real, ranges: _Ranges, ops: _Ops[Real]
) -> list[Joints[Real]]:
    """The four nominal solutions (front/back x elbow sign), angles in degrees; NaN if none."""
    tx, ty, tz = target
    g, r = pitch * DEG, roll * DEG
    # Tool offset from joint 4's origin in frame 1 (x forward in the arm plane, y the pitch axis
    # side, z up): d5 along the roll axis, d6 along the tool axis that the roll swings.
    off_x = -_D5 * ops.sin(g) + _D6 * ops.cos(g) * ops.sin(r)
    off_y = -_D6 * ops.cos(r)
    off_z = _D5 * ops.cos(g) + _D6 * ops.sin(g) * ops.sin(r)
    rho2 = tx**2 + ty**2
    branches: list[Joints[Real]] = []
    for front in (1.0, -1.0):
        # Likewise a target a little inside the circle the lateral offset sweeps.
        radial2 = rho2 - off_y**2
        radial2 = ops.where(radial2 > -2 * abs(off_y) * _SEED_SLACK_MM, radial2, math.nan)
        u = front * ops.sqrt(ops.maximum(radial2, 0.0))
        q1 = ops.arctan2(ty, tx) - ops.arctan2(off_y, u)
        x4, z4 = u - off_x, tz - off_z
        cos3 = (x4**2 + z4**2 - _L2**2 - _L3**2) / (2 * _L2 * _L3)
        # A target just beyond the nominal reach may be inside a calibrated arm's: seed it
        # from a nearly stretched elbow and let the Newton steps decide.
        cos3 = ops.where(abs(cos3) < _SEED_REACH, ops.clip(cos3, -_STRETCHED, _STRETCHED), math.nan)
        for elbow in (1.0, -1.0):
            q3 = elbow * ops.arccos(cos3)
            q2 = ops.arctan2(z4, x4) - ops.arctan2(_L3 * ops.sin(q3), _L2 + _L3 * ops.cos(q3))
            q4 = g - q2 - q3
            # Angles may come out a turn away from the limits' range.
            branches.append(
                (
                    ranges.into_range(0, q1 / DEG),
                    ranges.into_range(1, q2 / DEG),
                    ranges.into_range(2, q3 / DEG),
                    ranges.into_range(3, q4 / DEG),
                    ranges.into_range(4, r / DEG),
                )
            )
    return branches


def _inside(q: Joints[Real], ranges: _Ranges, margin_deg: float) -> Condition:
    """Whether all five joints are inside the limits less ``margin_deg`` (False for NaN)."""
    inside: Condition = True
    for angle, lower, upper in zip(q, ranges.lower, ranges.upper, strict=True):
        inside = inside & (angle >= lower + margin_deg) & (angle <= upper - margin_deg)
    return inside


def _branch_score(q: Joints[Real], ranges: _Ranges, margin_deg: float, ops: _Ops[Real]) -> Real:
    """How far a branch is from the middle of the joint ranges; inf outside the limits."""
    off = (q[0] - ranges.middle[0]) / ranges.half[0]
    total = off * off
    for angle, middle, half in zip(q[1:], ranges.middle[1:], ranges.half[1:], strict=True):
        off = (angle - middle) / half
        total = total + off * off
    return ops.where(_inside(q, ranges, margin_deg), total, math.inf)


def _newton_step(
    columns: Sequence[Vector[Real]], error: Vector[Real], ops: _Ops[Real]
) -> Vector[Real]:
    """Change of q1, q2, q3 that removes ``error`` to first order, q4 following as
    ``pitch - q2 - q3`` so the pitch stays as asked; ``columns`` are d(tool)/d(q1..q4)."""
    j1, j2, j3, j4 = columns
    return ops.solve3(j1, _minus(j2, j4), _minus(j3, j4), error)


def _minus(a: Vector[Real], b: Vector[Real]) -> Vector[Real]:
    return a[0] - b[0], a[1] - b[1], a[2] - b[2]


def inverse_kinematics(
    targets_mm: FloatArray,
    pitch_deg: FloatArray | float,
    roll_deg: FloatArray | float,
    params: FloatArray = NOMINAL,
    *,
    limits_deg: FloatArray,
    margin_deg: float = 0.0,
    tolerance_mm: float = 1e-6,
    max_iterations: int = 20,
) -> IKResult:
    """Joint angles that put the tool point at each target with the given wrist pitch and roll.

    ``targets_mm`` is (N, 3) in the robot's nominal base frame; ``pitch_deg`` and ``roll_deg``
    are scalars or (N,). Each angle comes back as the turn inside the arm's joint limits
    ``limits_deg`` (5, 2); targets with no solution inside them (shrunk by ``margin_deg``) come
    back with ``ok`` False.
    """
    ranges = _ranges(limits_deg)
    targets = np.atleast_2d(np.asarray(targets_mm, dtype=float))
    pitch = np.asarray(pitch_deg, dtype=float)
    roll = np.asarray(roll_deg, dtype=float)
    if targets.shape == (1, 3) and pitch.size == 1 and roll.size == 1:
        tx, ty, tz = targets.ravel().tolist()
        return _solve_one(
            (tx, ty, tz),
            pitch.ravel().tolist()[0],
            roll.ravel().tolist()[0],
            params,
            ranges,
            margin_deg,
            tolerance_mm,
            max_iterations,
        )
    return _solve_many(
        targets, pitch, roll, params, ranges, margin_deg, tolerance_mm, max_iterations
    )


def _solve_many(
    targets: FloatArray,
    pitch_deg: FloatArray,
    roll_deg: FloatArray,
    params: FloatArray,
    ranges: _Ranges,
    margin_deg: float,
    tolerance_mm: float,
    max_iterations: int,
) -> IKResult:
    """``inverse_kinematics`` of N targets (N, 3), vectorised."""
    n = targets.shape[0]
    pitch = np.broadcast_to(pitch_deg, (n,))
    roll = np.broadcast_to(roll_deg, (n,))
    q = _seed_many(targets, pitch, roll, ranges, margin_deg)
    solvable = np.all(np.isfinite(q), axis=1)
    qs = q[solvable].copy()
    goal = targets[solvable]
    residual = np.full(n, np.inf)
    active = np.ones(len(qs), dtype=bool)
    for _ in range(max_iterations + 1):
        lin = linearise(qs[active], params)
        error = goal[active] - lin.pose.position
        norm = np.linalg.norm(error, axis=1)
        residual[np.flatnonzero(solvable)[active]] = norm
        still = norm >= tolerance_mm
        if not still.any():
            break
        jac = lin.jacobian[still]
        columns = [(jac[:, 0, c], jac[:, 1, c], jac[:, 2, c]) for c in _JOINT_COLUMNS]
        moving = error[still]
        step = _newton_step(columns, (moving[:, 0], moving[:, 1], moving[:, 2]), _ARRAYS)
        rows = np.flatnonzero(active)[still]
        qs[rows, :3] += np.stack(step, axis=-1)
        for j in range(3):  # a long step may carry an angle a turn out of its range
            qs[rows, j] = ranges.into_range(j, qs[rows, j])
        qs[rows, 3] = ranges.into_range(3, pitch[solvable][rows] - qs[rows, 1] - qs[rows, 2])
        active[np.flatnonzero(active)[~still]] = False
    q[solvable] = qs
    ok = solvable & (residual < tolerance_mm) & _inside(tuple(q.T), ranges, margin_deg)
    return IKResult(q, ok, residual)


def _seed_many(
    targets: FloatArray, pitch: FloatArray, roll: FloatArray, ranges: _Ranges, margin_deg: float
) -> FloatArray:
    """Per target, the closed-form branch ``_branch_score`` prefers (N, 5); NaN if none."""
    with np.errstate(invalid="ignore"):
        branches = _closed_form(
            (targets[:, 0], targets[:, 1], targets[:, 2]), pitch, roll, ranges, _ARRAYS
        )
    score = np.stack([_branch_score(b, ranges, margin_deg, _ARRAYS) for b in branches])
    best = np.argmin(score, axis=0)
    # Per joint, each target's value from its best branch (no (4, N, 5) copy of all branches).
    chosen = np.stack([np.choose(best, [b[j] for b in branches]) for j in range(5)], axis=-1)
    seed: FloatArray = np.where(np.isfinite(score.min(axis=0))[:, None], chosen, np.nan)
    return seed


def _solve_one(
    target: Vector[float],
    pitch: float,
    roll: float,
    params: FloatArray,
    ranges: _Ranges,
    margin_deg: float,
    tolerance_mm: float,
    max_iterations: int,
) -> IKResult:
    """``inverse_kinematics`` of one target, in Python floats."""
    branches = _closed_form(target, pitch, roll, ranges, _FLOATS)
    scores = [_branch_score(b, ranges, margin_deg, _FLOATS) for b in branches]
    best = min(range(len(branches)), key=scores.__getitem__)
    if scores[best] == math.inf:
        return IKResult(np.full((1, 5), np.nan), np.array([False]), np.array([math.inf]))
    q = list(branches[best])
    links = link_transforms(params)
    residual = math.inf
    for _ in range(max_iterations + 1):
        frames: list[JointFrame] = []
        pose = pose_one(q, links, frames)
        position = (pose[3], pose[7], pose[11])
        error = _minus(target, position)
        residual = math.hypot(*error)
        if residual < tolerance_mm:
            break
        columns = [_joint_column(axis, origin, position) for axis, origin in frames[:4]]
        step = _newton_step(columns, error, _FLOATS)
        q[0] = ranges.into_range(0, q[0] + step[0])
        q[1] = ranges.into_range(1, q[1] + step[1])
        q[2] = ranges.into_range(2, q[2] + step[2])
        q[3] = ranges.into_range(3, pitch - q[1] - q[2])
    joints = (q[0], q[1], q[2], q[3], q[4])
    ok = residual < tolerance_mm and bool(_inside(joints, ranges, margin_deg))
    return IKResult(np.array([q]), np.array([ok]), np.array([residual]))


def _joint_column(
    axis: Vector[float], origin: Vector[float], point: Vector[float]
) -> Vector[float]:
    """How ``point`` moves per degree of the joint turning about ``axis`` through ``origin``."""
    dx, dy, dz = point[0] - origin[0], point[1] - origin[1], point[2] - origin[2]
    return (
        (axis[1] * dz - axis[2] * dy) * DEG,
        (axis[2] * dx - axis[0] * dz) * DEG,
        (axis[0] * dy - axis[1] * dx) * DEG,
    )
