"""The five poses of an ISO 9283 pose accuracy and repeatability test, and one wrist orientation
that reaches them all.

ISO 9283 puts its five test poses on one diagonal plane of the test cube (the largest cube of the
working space, ``katanad.poses.iso9283.largest_cube``). The standard draws the cube's corners in
a figure; katanad numbers them as follows, with ``(x0, y0, z0)`` the cube's ``corner`` and
``x1 = x0 + side`` (likewise ``y1``, ``z1``)::

    bottom face (z0):  C1 = (x0, y0, z0)  C2 = (x1, y0, z0)  C3 = (x1, y1, z0)  C4 = (x0, y1, z0)
    top face (z1):     C5 = (x0, y0, z1)  C6 = (x1, y0, z1)  C7 = (x1, y1, z1)  C8 = (x0, y1, z1)

The test plane is one of the cube's six diagonal planes, each holding two opposite edges, named
by its four corners in order round the rectangle: ``C1-C2-C7-C8`` (the default), ``C3-C4-C5-C6``,
``C1-C4-C7-C6``, ``C2-C3-C8-C5``, ``C1-C5-C7-C3``, ``C2-C6-C8-C4``. Exactly these six names are
accepted (not the same corners in another order). In each, the first and third named corners are
diagonally opposite, as are the second and fourth.

The poses: P1 is the cube's centre; P2..P5 lie on the plane's diagonals at 10 % of the diagonal's
length from the first..fourth named corner, ``P_k = C + 0.1 (C_opposite - C)``. P1 is then the
centroid of P2..P5, and all five lie in the plane.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from katanad.kinematics.forward import frame_origins
from katanad.kinematics.inverse import inverse_kinematics
from katanad.kinematics.model import FloatArray
from katanad.poses.iso9283 import FLOOR_Z_MM, Cube, WorkspaceLimits

#: The unit-cube coordinates (0 = minimum, 1 = maximum, per axis) of corners C1..C8.
CORNER_UNITS: dict[str, tuple[int, int, int]] = {
    "C1": (0, 0, 0),
    "C2": (1, 0, 0),
    "C3": (1, 1, 0),
    "C4": (0, 1, 0),
    "C5": (0, 0, 1),
    "C6": (1, 0, 1),
    "C7": (1, 1, 1),
    "C8": (0, 1, 1),
}
#: The six diagonal planes, by their corners in order round the rectangle.
PLANES: tuple[str, ...] = (
    "C1-C2-C7-C8",
    "C3-C4-C5-C6",
    "C1-C4-C7-C6",
    "C2-C3-C8-C5",
    "C1-C5-C7-C3",
    "C2-C6-C8-C4",
)
DEFAULT_PLANE = PLANES[0]
POSE_NAMES: tuple[str, ...] = ("P1", "P2", "P3", "P4", "P5")
#: Where P2..P5 sit along the diagonal from their corner, as a fraction of its length.
CORNER_FRACTION = 0.1
#: Worst-joint distances (deg) this close count as a tie in ``common_orientation``.
TIE_DEG = 1e-6
#: ``common_orientation_cube``'s default scales: 1.0 down to 0.1 in steps of 0.025.
DEFAULT_SCALES: tuple[float, ...] = tuple(np.round(np.arange(1.0, 0.0999, -0.025), 3).tolist())


class NoCommonOrientationError(ValueError):
    """No wrist orientation of the grid reaches all the test poses."""


@dataclass(frozen=True)
class IsoPoses:
    """The five test positions (5, 3) in mm, nominal base frame, named P1..P5, and the plane's
    name and its four corners (4, 3) in the order the name gives them."""

    names: tuple[str, ...]
    positions_mm: FloatArray
    plane: str
    corners_mm: FloatArray


def plane_corners(cube: Cube, plane: str = DEFAULT_PLANE) -> FloatArray:
    """The four corners (4, 3) in mm of one of the cube's diagonal planes, in the name's order."""
    if plane not in PLANES:
        raise ValueError(f"unknown ISO 9283 test plane {plane!r}: use one of {', '.join(PLANES)}")
    units = np.array([CORNER_UNITS[name] for name in plane.split("-")], dtype=float)
    corners: FloatArray = np.asarray(cube.corner, dtype=float) + cube.side * units
    return corners


def iso_poses(cube: Cube, plane: str = DEFAULT_PLANE) -> IsoPoses:
    """P1..P5 of ISO 9283 on the named diagonal plane of ``cube`` (module docstring)."""
    corners = plane_corners(cube, plane)
    opposite = np.roll(corners, -2, axis=0)  # corner k's diagonal partner is corner k + 2
    near_corners = corners + CORNER_FRACTION * (opposite - corners)
    centre = np.asarray(cube.centre, dtype=float)[None, :]
    positions: FloatArray = np.concatenate([centre, near_corners], axis=0)
    return IsoPoses(POSE_NAMES, positions, plane, corners)


def common_orientation(
    positions_mm: FloatArray, params: FloatArray, limits: WorkspaceLimits
) -> tuple[float, float]:
    """One wrist (pitch_deg, roll_deg) from the limits' grids that reaches every position.

    An orientation qualifies when ``inverse_kinematics`` with ``params`` puts the tool at every
    position with all joints inside the joint limits less ``limits.joint_margin_deg``, and, as
    ``largest_cube`` demands of its cells, forearm, wrist and tool point stay
    ``limits.floor_clearance_mm`` above the table. Among those the rule picks the one whose
    worst joint is furthest from its limits: the largest value of the smallest distance in
    degrees between any joint angle, at any position, and the nearer end of that joint's range
    (orientations within ``TIE_DEG`` of the best count as tied; of those, the one with the
    largest mean distance over all joints and positions wins, then the first in grid order,
    pitch major). None qualifying raises ``NoCommonOrientationError``, which says how many
    orientations reach each position.

    Wrist pitch and roll are the arm's own (``inverse_kinematics``): with joint 1 turning the
    arm towards each position, the tool's orientation in the base frame still differs between
    positions by a rotation about the base z axis; a 5-joint arm has no other choice.
    """
    targets = np.atleast_2d(np.asarray(positions_mm, dtype=float))
    pitch, roll = _grid(limits)
    worst, mean, reaches = _worst_margins(targets[None], params, limits)
    if not np.isfinite(worst[0]).any():
        counts = ", ".join(f"P{i + 1}: {c}" for i, c in enumerate(reaches[0].sum(axis=0).tolist()))
        raise NoCommonOrientationError(
            f"no wrist orientation of the {pitch.size} in the pitch x roll grid reaches all "
            f"{targets.shape[0]} test poses within the joint limits less "
            f"{limits.joint_margin_deg:g} deg and {limits.floor_clearance_mm:g} mm above the "
            f"table (orientations reaching each pose: {counts}); use a smaller cube "
            "(common_orientation_cube) or another plane"
        )
    tied = worst[0] >= worst[0].max() - TIE_DEG
    best = int(np.argmax(np.where(tied, mean[0], -np.inf)))
    return float(pitch[best]), float(roll[best])


def common_orientation_cube(
    cube: Cube,
    params: FloatArray,
    limits: WorkspaceLimits,
    plane: str = DEFAULT_PLANE,
    scales: tuple[float, ...] = DEFAULT_SCALES,
) -> Cube:
    """The largest cube concentric with ``cube``, its side ``cube.side`` times one of ``scales``,
    whose five test poses on ``plane`` have a ``common_orientation``.

    The largest cube of the workspace holds only positions each reachable in *some* orientation;
    its test poses near the corners rarely share one (for the Katana 450's 200 mm lateral tool
    offset and the default workspace, none does, on any plane). All scales are tried in one IK
    call. None works: ``NoCommonOrientationError``.
    """
    factors = np.asarray(scales, dtype=float)
    centre = np.asarray(cube.centre, dtype=float)
    unit = iso_poses(Cube(np.full(3, -0.5), 1.0), plane).positions_mm  # about the origin
    targets = centre + cube.side * factors[:, None, None] * unit
    worst, _, _ = _worst_margins(targets, params, limits)
    feasible = np.isfinite(worst).any(axis=1)
    if not feasible.any():
        raise NoCommonOrientationError(
            f"no cube concentric with the {cube.side:g} mm one, down to "
            f"{cube.side * factors.min():g} mm, has ISO 9283 poses on {plane} that one wrist "
            "orientation of the grid reaches"
        )
    side = cube.side * float(factors[feasible].max())
    return Cube(centre - side / 2, side)


def _grid(limits: WorkspaceLimits) -> tuple[FloatArray, FloatArray]:
    """The limits' (pitch, roll) grid flattened, pitch major: two (k,) arrays in degrees."""
    pitch, roll = np.meshgrid(limits.pitch_grid_deg, limits.roll_grid_deg, indexing="ij")
    return pitch.ravel(), roll.ravel()


def _worst_margins(
    targets: FloatArray, params: FloatArray, limits: WorkspaceLimits
) -> tuple[FloatArray, FloatArray, NDArray[np.bool_]]:
    """For m sets of n positions (m, n, 3) and each of the k grid orientations: the smallest
    and the mean distance (deg) of the joints from their limits over a set, both -inf where the
    orientation does not reach the whole set (m, k); and which positions each orientation
    reaches (m, k, n). One IK call on all m x k x n combinations."""
    m, n = targets.shape[:2]
    pitch, roll = _grid(limits)
    k = pitch.size
    # Set major, then orientation, then position.
    tiled = np.broadcast_to(targets[:, None], (m, k, n, 3)).reshape(-1, 3)
    result = inverse_kinematics(
        tiled,
        np.tile(np.repeat(pitch, n), m),
        np.tile(np.repeat(roll, n), m),
        params,
        limits_deg=limits.joint_array(),
        margin_deg=limits.joint_margin_deg,
    )
    ok = result.ok.copy()
    if ok.any():
        origins = frame_origins(result.q[ok], params)[:, 3:, 2]  # forearm, wrist, tool point
        ok[ok] = np.all(origins > FLOOR_Z_MM + limits.floor_clearance_mm, axis=1)
    reaches = ok.reshape(m, k, n)
    q = result.q.reshape(m, k, n, 5)
    with np.errstate(invalid="ignore"):
        joints = limits.joint_array()
        to_limit = np.minimum(q - joints[:, 0], joints[:, 1] - q)
    every = reaches.all(axis=2)
    worst: FloatArray = np.where(every, to_limit.min(axis=(2, 3)), -np.inf)
    mean: FloatArray = np.where(every, to_limit.mean(axis=(2, 3)), -np.inf)
    return worst, mean, reaches
