"""Order measurement poses so every step changes all five joints, and the moves stay short.

The paper sequences its measurements "such that all five joints angle change when moving from
one pose to another": a step that leaves a joint still would leave that joint's errors
unexcited between two measurements. Here each step must change every joint by at least
``min_change_deg``; among orders that do, a short total move time is sought with a heuristic
(this is a travelling-salesman path): greedy nearest neighbour from several starts, then 2-opt
segment reversals that keep every step admissible. A synchronised move lasts as long as its
slowest joint's trapezoidal profile. With a unidirectional final approach every step is two
moves: to a point ``lead_in_deg`` below the pose on every joint, then the lead-in up to it;
the order is planned with that cost, and ``PoseOrder.lead_in_s`` says what it adds.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from katanad.kinematics.model import FloatArray


class SequencingError(ValueError):
    """No order of the poses changes all five joints at every step."""


@dataclass(frozen=True)
class Motion:
    """Per-joint profile limits of a synchronised move (deg/s, deg/s^2)."""

    velocity_deg_s: FloatArray
    acceleration_deg_s2: FloatArray


@dataclass(frozen=True)
class PoseOrder:
    """A measuring order of the poses and what it costs against the order given."""

    order: NDArray[np.intp]  # indices into the given poses, in measuring order
    total_s: float  # planned sum of move times
    unordered_s: float  # the same for the poses in the order given
    unordered_violations: int  # steps of the given order that leave some joint (nearly) still
    #: what a unidirectional approach's lead-ins add to ``total_s`` over moving straight to
    #: each pose of the same order (0 without them)
    lead_in_s: float = 0.0


def move_time(delta_deg: FloatArray, motion: Motion) -> FloatArray:
    """Duration of synchronised moves (..., 5 joint deltas): the slowest joint's profile."""
    d = np.abs(delta_deg)
    v, a = motion.velocity_deg_s, motion.acceleration_deg_s2
    cruise = d / v + v / a  # reaches full speed
    triangle = 2.0 * np.sqrt(d / a)  # too short to reach it
    per_joint = np.where(d >= v * v / a, cruise, triangle)
    duration: FloatArray = per_joint.max(axis=-1)
    return duration


def _path_cost(order: NDArray[np.intp], cost: FloatArray) -> float:
    return float(cost[order[:-1], order[1:]].sum())


def _greedy(start: int, cost: FloatArray, fewest_exits: bool) -> NDArray[np.intp] | None:
    """A path through all poses, each step to the nearest admissible unvisited pose, or (with
    ``fewest_exits``, Warnsdorff's rule) to the one with fewest admissible ways on, nearest
    first among those, which rarely paints itself into a corner."""
    n = cost.shape[0]
    admissible = np.isfinite(cost)
    visited = np.zeros(n, dtype=bool)
    order = [start]
    visited[start] = True
    for _ in range(n - 1):
        row = np.where(visited, np.inf, cost[order[-1]])
        if fewest_exits:
            exits = (admissible & ~visited[None, :]).sum(axis=1).astype(float)
            row = np.where(np.isfinite(row), exits * 1e6 + row, np.inf)
        nxt = int(np.argmin(row))
        if not np.isfinite(row[nxt]):
            return None
        order.append(nxt)
        visited[nxt] = True
    return np.array(order, dtype=np.intp)


def _two_opt(order: NDArray[np.intp], cost: FloatArray, max_sweeps: int = 50) -> NDArray[np.intp]:
    """Reverse segments order[i..j] while that shortens the path (inadmissible steps cost inf)."""
    order = order.copy()
    n = order.size
    for _ in range(max_sweeps):
        improved = False
        for i in range(1, n - 1):
            a, b = order[i - 1], order[i]
            j = np.arange(i + 1, n)
            c = order[j]
            d = order[np.minimum(j + 1, n - 1)]  # the pose after the segment (none at the end)
            last = j == n - 1
            old = cost[a, b] + np.where(last, 0.0, cost[c, d])
            new = cost[a, c] + np.where(last, 0.0, cost[b, d])
            gain = old - new
            best = int(np.argmax(gain))
            if gain[best] > 1e-9:
                order[i : j[best] + 1] = order[i : j[best] + 1][::-1]
                improved = True
        if not improved:
            break
    return order


def sequence_poses(
    q_deg: FloatArray,
    motion: Motion,
    min_change_deg: float = 2.0,
    starts: int = 8,
    progress: Callable[[int, int], None] | None = None,
    lead_in_deg: float = 0.0,
) -> PoseOrder:
    """An admissible, short measuring order of the poses (N, 5).

    Greedy paths from ``starts`` poses (nearest and fewest-exits each) are refined by 2-opt and
    the shortest kept. ``progress(refined, total)`` is called after each path's refinement:
    ordering 1000 poses takes tens of seconds. ``lead_in_deg`` > 0: every pose is reached by
    way of a point that far below it on every joint (a unidirectional final approach)."""
    q = np.asarray(q_deg, dtype=float)
    n = q.shape[0]
    delta = q[None, :, :] - q[:, None, :]
    straight = move_time(delta, motion)
    cost = straight
    if lead_in_deg > 0:
        lead_in = float(move_time(np.full(q.shape[-1], lead_in_deg), motion))
        cost = move_time(delta - lead_in_deg, motion) + lead_in
    admissible = np.all(np.abs(delta) >= min_change_deg, axis=-1)
    constrained = np.where(admissible, cost, np.inf)
    given = np.arange(n, dtype=np.intp)
    unordered = _path_cost(given, cost)
    violations = int((~admissible[given[:-1], given[1:]]).sum())
    if n < 2:
        return PoseOrder(given, 0.0, 0.0, 0)
    candidates = [
        order
        for start in np.linspace(0, n - 1, min(starts, n)).astype(int)
        for fewest_exits in (False, True)
        if (order := _greedy(int(start), constrained, fewest_exits)) is not None
    ]
    if not candidates:
        raise SequencingError(
            f"no order of the {n} poses changes every joint by {min_change_deg:g} deg at each "
            "step; vary the poses more or lower the minimum change"
        )
    improved = []
    for order in candidates:
        improved.append(_two_opt(order, constrained))
        if progress is not None:
            progress(len(improved), len(candidates))
    best = min(improved, key=lambda o: _path_cost(o, constrained))
    total = _path_cost(best, cost)
    return PoseOrder(best, total, unordered, violations, total - _path_cost(best, straight))
