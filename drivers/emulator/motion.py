"""Motion primitives of the emulated drives, in encoder counts and emulated seconds.

A drive's position is a pure function of time since its current segment started, evaluated
lazily whenever something samples it (SYNC, SDO read, the true-pose query): no motion thread.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass


class Clock:
    """Emulated time: ``speed`` times real time; speed 0 means every motion is already over."""

    def __init__(self, speed: float) -> None:
        if speed < 0 or not math.isfinite(speed):
            raise ValueError(f"speed must be a finite number >= 0, got {speed}")
        self.speed = speed
        self._origin = time.monotonic()

    def now(self) -> float:
        return (time.monotonic() - self._origin) * self.speed

    def since(self, t0: float) -> float:
        """Emulated seconds since ``t0`` (infinite at speed 0)."""
        return math.inf if self.speed == 0 else self.now() - t0


@dataclass(frozen=True)
class Trapezoid:
    """A rest-to-rest move from ``p0`` to ``p1`` with velocity limit and acceleration/deceleration
    (triangular when the distance is too short to reach the velocity)."""

    p0: float
    p1: float
    v: float
    a: float
    d: float

    @property
    def _shape(self) -> tuple[float, float, float, float]:
        """(peak velocity, accel time, cruise time, decel time)."""
        dist = abs(self.p1 - self.p0)
        v = self.v
        if v * v / (2 * self.a) + v * v / (2 * self.d) > dist:
            v = math.sqrt(2 * dist * self.a * self.d / (self.a + self.d))
        t_a, t_d = v / self.a, v / self.d
        cruise = (dist - v * t_a / 2 - v * t_d / 2) / v if v > 0 else 0.0
        return v, t_a, max(cruise, 0.0), t_d

    @property
    def duration(self) -> float:
        _, t_a, t_c, t_d = self._shape
        return t_a + t_c + t_d

    def at(self, tau: float) -> tuple[float, float]:
        """(position, velocity) ``tau`` seconds after the start."""
        v, t_a, t_c, t_d = self._shape
        sign = 1.0 if self.p1 >= self.p0 else -1.0
        total = t_a + t_c + t_d
        if tau >= total:
            return self.p1, 0.0
        if tau < t_a:
            s, vel = self.a * tau * tau / 2, self.a * tau
        elif tau < t_a + t_c:
            s, vel = v * t_a / 2 + v * (tau - t_a), v
        else:
            left = total - tau
            s, vel = abs(self.p1 - self.p0) - self.d * left * left / 2, self.d * left
        return self.p0 + sign * s, sign * vel


@dataclass(frozen=True)
class Brake:
    """Decelerate from ``v0`` at ``p0`` to rest with deceleration ``d`` (a quick stop)."""

    p0: float
    v0: float
    d: float

    @property
    def duration(self) -> float:
        return abs(self.v0) / self.d

    def at(self, tau: float) -> tuple[float, float]:
        tau = min(tau, self.duration)
        sign = 1.0 if self.v0 >= 0 else -1.0
        return (
            self.p0 + self.v0 * tau - sign * self.d * tau * tau / 2,
            self.v0 - sign * self.d * tau,
        )


def hold(position: float) -> Trapezoid:
    """A segment that stays at ``position``."""
    return Trapezoid(position, position, 1.0, 1.0, 1.0)
