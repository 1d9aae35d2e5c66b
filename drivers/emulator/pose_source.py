"""Where the tracker emulator's tool really is: the arm emulator, or a pose at settable joints."""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Protocol

import numpy as np

from ..arrays import FloatArray

#: A tool pose: position (3,) in mm and rotation (3, 3), in the robot's base frame.
ToolPose = tuple[FloatArray, FloatArray]


class PoseSource(Protocol):
    """Where the emulated tool really is: the arm emulator, or :class:`JointPoseSource`."""

    def true_tool_pose(self) -> ToolPose:
        """Tool point (3,) in mm and rotation (3, 3), in the robot's nominal base frame."""
        ...


class JointPoseSource:
    """An (instantly moving) arm at settable joint angles, for running without the arm emulator:
    ``pose_at(q_deg)`` is where its tool really is at joint angles ``q_deg``, in degrees."""

    def __init__(self, pose_at: Callable[[FloatArray], ToolPose], q_deg: FloatArray) -> None:
        self._pose_at = pose_at
        self._lock = threading.Lock()
        self._q = np.array(q_deg, dtype=float)
        if self._q.ndim != 1:
            raise ValueError(f"joint angles must be one vector, got shape {self._q.shape}")

    def set_joints(self, q_deg: FloatArray) -> None:
        """Move the arm to joint angles ``q_deg`` in degrees, one per joint."""
        q = np.array(q_deg, dtype=float)
        if q.shape != self._q.shape:
            raise ValueError(f"joint angles must be {self._q.shape}, got {q.shape}")
        with self._lock:
            self._q = q

    def true_tool_pose(self) -> ToolPose:
        """Where ``pose_at`` puts the tool at the current joints."""
        with self._lock:
            q = self._q
        return self._pose_at(q)
