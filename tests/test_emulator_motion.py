"""Trapezoidal profiles, quick-stop braking and the emulated clock."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from katanad.drivers.emulator.motion import Brake, Clock, Trapezoid, hold


def test_trapezoid_reaches_velocity_cruises_and_stops() -> None:
    move = Trapezoid(p0=100.0, p1=-900.0, v=200.0, a=400.0, d=800.0)
    # accel 0.5 s (50 counts), decel 0.25 s (25 counts), cruise 925 counts at 200/s
    assert move.duration == pytest.approx(0.5 + 925 / 200 + 0.25)
    assert move.at(0.5) == pytest.approx((50.0, -200.0))
    assert move.at(2.0) == pytest.approx((-250.0, -200.0))
    assert move.at(move.duration) == (-900.0, 0.0)
    assert move.at(math.inf) == (-900.0, 0.0)


def test_short_move_is_a_triangle_and_continuous() -> None:
    move = Trapezoid(p0=0.0, p1=10.0, v=1000.0, a=100.0, d=100.0)
    assert move.duration == pytest.approx(2 * math.sqrt(10.0 / 100.0))
    t = np.linspace(0.0, move.duration, 2001)
    pos = np.array([move.at(x)[0] for x in t])
    assert np.all(np.diff(pos) >= 0)
    assert np.max(np.abs(np.diff(pos))) < 0.05
    assert max(move.at(x)[1] for x in t) < 1000.0


def test_brake_stops_at_v_squared_over_two_d() -> None:
    brake = Brake(p0=5.0, v0=-300.0, d=1500.0)
    assert brake.duration == pytest.approx(0.2)
    assert brake.at(10.0) == pytest.approx((5.0 - 300.0**2 / 3000.0, 0.0))
    assert hold(7.0).at(math.inf) == (7.0, 0.0)


def test_clock_speed() -> None:
    assert Clock(0).since(123.0) == math.inf
    fast = Clock(1000.0)
    t0, wall0 = fast.now(), time.monotonic()
    time.sleep(0.05)
    emulated, wall = fast.since(t0), time.monotonic() - wall0
    assert emulated == pytest.approx(1000.0 * wall, rel=0.05)  # time runs 1000x faster
    with pytest.raises(ValueError, match="speed"):
        Clock(-1.0)
