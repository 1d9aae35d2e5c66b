"""Tracker frame <-> robot nominal base frame.

Convention: a :class:`BaseTransform` is the pose of the robot's nominal base frame expressed in the
tracker frame, so ``p_tracker = R @ p_base + t`` and ``p_base = R.T @ (p_tracker - t)``. The
paper's tracker frame is the arm's structural base; the nominal base sits at [55 55 201.5] mm in
it (the nominal base is 201.5 mm above the structural base): ``t = (55, 55, 201.5)``, ``R = I``.
Worked example (more in protocols/tracker/README.md): the tool point at q = 0, (329.0, -200.0,
147.3) in the base frame, is (384.0, -145.0, 348.8) in the tracker frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..arrays import FloatArray
from .rigid import kabsch


def _frozen(values: FloatArray, shape: tuple[int, ...], what: str) -> FloatArray:
    array = np.array(values, dtype=float)
    if array.shape != shape or not np.all(np.isfinite(array)):
        raise ValueError(f"{what} must be finite with shape {shape}, got {array.shape}")
    array.setflags(write=False)
    return array


@dataclass(frozen=True)
class BaseTransform:
    """Pose of the nominal base in the tracker frame: ``p_tracker = rotation @ p_base + t``."""

    translation: FloatArray
    rotation: FloatArray = field(default_factory=lambda: np.eye(3))

    def __post_init__(self) -> None:
        object.__setattr__(self, "translation", _frozen(self.translation, (3,), "translation"))
        rotation = _frozen(self.rotation, (3, 3), "rotation")
        if (
            not np.allclose(rotation @ rotation.T, np.eye(3), atol=1e-6)
            or np.linalg.det(rotation) < 0
        ):
            raise ValueError("rotation must be a proper rotation matrix")
        object.__setattr__(self, "rotation", rotation)


#: The paper's structural-base offset (section 4): tracker frame = structural base.
PAPER_BASE = BaseTransform(np.array([55.0, 55.0, 201.5]))
#: Tracker frame = nominal base frame.
IDENTITY_BASE = BaseTransform(np.zeros(3))


def tracker_to_base(points: FloatArray, transform: BaseTransform) -> FloatArray:
    """Points (..., 3) in the tracker frame to the nominal base: ``R.T @ (p - t)``."""
    out: FloatArray = (np.asarray(points, dtype=float) - transform.translation) @ transform.rotation
    return out


def base_to_tracker(points: FloatArray, transform: BaseTransform) -> FloatArray:
    """Points (..., 3) in the nominal base to the tracker frame: ``R @ p + t``."""
    out: FloatArray = np.asarray(points, dtype=float) @ transform.rotation.T + transform.translation
    return out


def rotation_to_base(rotation: FloatArray, transform: BaseTransform) -> FloatArray:
    """Orientations (..., 3, 3) measured in the tracker frame, in the base frame: ``R.T @ Q``."""
    out: FloatArray = transform.rotation.T @ np.asarray(rotation, dtype=float)
    return out


def rotation_to_tracker(rotation: FloatArray, transform: BaseTransform) -> FloatArray:
    """Orientations (..., 3, 3) in the base frame, expressed in the tracker frame: ``R @ Q``."""
    out: FloatArray = transform.rotation @ np.asarray(rotation, dtype=float)
    return out


def identify_base_transform(tracker_points: FloatArray, base_points: FloatArray) -> BaseTransform:
    """The rigid transform that best maps base-frame points onto their tracker measurements.

    ``base_points`` (N, 3) are usually the nominal model's tool points at the measured poses, so
    the result also absorbs the part of the arm's kinematic error that looks like a base motion.
    """
    tracker = np.asarray(tracker_points, dtype=float)
    base = np.asarray(base_points, dtype=float)
    if tracker.shape != base.shape or tracker.ndim != 2 or tracker.shape[1] != 3:
        raise ValueError(f"point sets must both be (N, 3), got {tracker.shape} and {base.shape}")
    if len(tracker) < 3:
        raise ValueError("at least three non-collinear points are needed to fix a base transform")
    fit = kabsch(base, tracker[None])
    if not np.all(np.isfinite(fit.translation)):
        raise ValueError("tracker points must be finite")
    return BaseTransform(fit.translation[0], fit.rotation[0])
