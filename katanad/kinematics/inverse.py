"""Position-only inverse kinematics of the 5-DOF Katana 450.

A tool position fixes three of the five joints; the other two are free choices the caller makes:
the wrist **pitch** ``q2 + q3 + q4`` (the angle of the wrist-roll axis in the arm's plane) and
the wrist **roll** ``q5``. With both fixed, the tool offset from joint 4 is a known vector, so
joint 1 follows from the horizontal distance and joints 2 and 3 from a planar two-link problem.
That closed form is exact for the nominal model; for any other parameter set (a calibrated arm)
it seeds a few Newton steps on the full model, holding pitch and roll.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from katanad.kinematics.forward import DEG, linearise, wrap_degrees
from katanad.kinematics.model import INDEX, JOINT_LIMITS, NOMINAL, FloatArray, within_limits

_L2 = NOMINAL[INDEX["a2"]]
_L3 = NOMINAL[INDEX["a3"]]
_D5 = NOMINAL[INDEX["d5"]]
_D6 = NOMINAL[INDEX["d6"]]
_SEED_REACH = 1.01
_SEED_SLACK_MM = 1.0
_STRETCHED = 1.0 - 1e-6
_JOINT_COLUMNS = [INDEX["theta1"], INDEX["theta2"], INDEX["theta3"], INDEX["theta4"]]


@dataclass(frozen=True)
class IKResult:
    """Joint angles (N, 5, degrees), which targets were solved within limits, residual in mm."""

    q: FloatArray
    ok: NDArray[np.bool_]
    residual_mm: FloatArray


def _closed_form_branches(targets: FloatArray, pitch: FloatArray, roll: FloatArray) -> FloatArray:
    """The four nominal solutions (front/back x elbow sign), shape (4, N, 5); NaN if none."""
    g, r = pitch * DEG, roll * DEG
    # Tool offset from joint 4's origin in frame 1 (x forward in the arm plane, y the pitch axis
    # side, z up): d5 along the roll axis, d6 along the tool axis that the roll swings.
    off_x = -_D5 * np.sin(g) + _D6 * np.cos(g) * np.sin(r)
    off_y = -_D6 * np.cos(r)
    off_z = _D5 * np.cos(g) + _D6 * np.sin(g) * np.sin(r)
    rho2 = targets[:, 0] ** 2 + targets[:, 1] ** 2
    branches = []
    with np.errstate(invalid="ignore"):
        for front in (1.0, -1.0):
            # Likewise a target a little inside the circle the lateral offset sweeps.
            radial2 = rho2 - off_y**2
            radial2 = np.where(radial2 > -2 * np.abs(off_y) * _SEED_SLACK_MM, radial2, np.nan)
            u = front * np.sqrt(np.maximum(radial2, 0.0))
            q1 = np.arctan2(targets[:, 1], targets[:, 0]) - np.arctan2(off_y, u)
            x4, z4 = u - off_x, targets[:, 2] - off_z
            cos3 = (x4**2 + z4**2 - _L2**2 - _L3**2) / (2 * _L2 * _L3)
            # A target just beyond the nominal reach may be inside a calibrated arm's: seed it
            # from a nearly stretched elbow and let the Newton steps decide.
            cos3 = np.where(
                np.abs(cos3) < _SEED_REACH, np.clip(cos3, -_STRETCHED, _STRETCHED), np.nan
            )
            for elbow in (1.0, -1.0):
                q3 = elbow * np.arccos(cos3)
                q2 = np.arctan2(z4, x4) - np.arctan2(_L3 * np.sin(q3), _L2 + _L3 * np.cos(q3))
                q4 = g - q2 - q3
                q = np.stack([q1, q2, q3, q4, np.broadcast_to(r, q1.shape)], axis=-1) / DEG
                # Angles may come out a turn away from the limits' range.
                branches.append(wrap_degrees(q))
    return np.stack(branches)


def _pick_branch(branches: FloatArray, margin_deg: float) -> FloatArray:
    """Per target, the in-limit branch nearest the middle of the joint ranges (NaN if none)."""
    middle = JOINT_LIMITS.mean(axis=1)
    half = np.diff(JOINT_LIMITS, axis=1)[:, 0] / 2
    valid = within_limits(branches, margin_deg) & np.all(np.isfinite(branches), axis=-1)
    score = np.where(valid, np.nansum(((branches - middle) / half) ** 2, axis=-1), np.inf)
    best = np.argmin(score, axis=0)
    chosen = np.take_along_axis(branches, best[None, :, None], axis=0)[0]
    return np.where(np.isfinite(score.min(axis=0))[:, None], chosen, np.nan)


def inverse_kinematics(
    targets_mm: FloatArray,
    pitch_deg: FloatArray | float,
    roll_deg: FloatArray | float,
    params: FloatArray = NOMINAL,
    margin_deg: float = 0.0,
    tolerance_mm: float = 1e-6,
    max_iterations: int = 20,
) -> IKResult:
    """Joint angles that put the tool point at each target with the given wrist pitch and roll.

    ``targets_mm`` is (N, 3) in the robot's nominal base frame; ``pitch_deg`` and ``roll_deg``
    are scalars or (N,). Targets with no solution inside the joint limits (shrunk by
    ``margin_deg``) come back with ``ok`` False.
    """
    targets = np.atleast_2d(np.asarray(targets_mm, dtype=float))
    n = targets.shape[0]
    pitch = np.broadcast_to(np.asarray(pitch_deg, dtype=float), (n,))
    roll = np.broadcast_to(np.asarray(roll_deg, dtype=float), (n,))
    q = _pick_branch(_closed_form_branches(targets, pitch, roll), margin_deg)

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
        j1, j2, j3, j4 = (lin.jacobian[still][:, :, c] for c in _JOINT_COLUMNS)
        # Unknowns q1, q2, q3 with q4 = pitch - q2 - q3 so the pitch stays as asked; the
        # pseudo-inverse keeps a singular configuration (stretched arm) from blowing up.
        basis = np.stack([j1, j2 - j4, j3 - j4], axis=-1)
        step = (np.linalg.pinv(basis) @ error[still][..., None])[..., 0]
        rows = np.flatnonzero(active)[still]
        qs[rows, :3] += step
        qs[rows, 3] = wrap_degrees(pitch[solvable][rows] - qs[rows, 1] - qs[rows, 2])
        active[np.flatnonzero(active)[~still]] = False
    q[solvable] = qs
    ok = solvable & (residual < tolerance_mm) & within_limits(q, margin_deg)
    return IKResult(q, ok, residual)
