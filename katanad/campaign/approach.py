"""Which way each joint last travelled, as the campaign moved the arm: the side its gear play is
taken up on at a pose (``backlash`` in the identification)."""

from __future__ import annotations

import numpy as np

from katanad.kinematics.model import N_JOINTS, FloatArray

#: A joint that moves less than this (deg) keeps its direction: a re-move onto the same pose is
#: within the servo's settling noise, and says nothing about which side the play is on.
MIN_TRAVEL_DEG = 0.05


class Approach:
    """The direction (+1, -1; 0 unknown) of each joint's last travel. ``start`` with where the
    arm stands once connected; ``move`` before each move; ``arrived`` with where it settled."""

    def __init__(self, direction: FloatArray | None = None) -> None:
        """``direction``: what is known before the first move (unknown, 0, if None)."""
        start = np.zeros(N_JOINTS) if direction is None else np.asarray(direction)
        self.direction = start.astype(np.int64)
        self._here: FloatArray | None = None

    def start(self, q_deg: FloatArray) -> None:
        self._here = np.asarray(q_deg, dtype=float)

    def move(self, target_deg: FloatArray) -> None:
        target = np.asarray(target_deg, dtype=float)
        if self._here is not None:
            travel = target - self._here
            moved = np.abs(travel) > MIN_TRAVEL_DEG
            self.direction = np.where(moved, np.sign(travel), self.direction).astype(np.int64)
        self._here = target

    def arrived(self, q_deg: FloatArray) -> None:
        self._here = np.asarray(q_deg, dtype=float)

    def directions(self) -> tuple[int, ...]:
        return tuple(int(d) for d in self.direction)
