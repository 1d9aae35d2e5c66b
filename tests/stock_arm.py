"""The stock Katana 450 as the tests take it: its joint ranges in model angles, the stops homing
drives it to, and the workspace a plan's poses are found in on it."""

from __future__ import annotations

import numpy as np

from katanad.arm.coding import STOCK_LIMITS_DEG, counts_to_model
from katanad.drivers.katana.encoding import ENCODER_OFFSET
from katanad.kinematics.model import FloatArray
from katanad.poses.iso9283 import WorkspaceLimits

#: Model angles of the mechanical stops homing drives to: each joint's encoderOffset.
AT_THE_STOPS: FloatArray = counts_to_model(ENCODER_OFFSET)
#: Where poses are placed on a stock arm with the plan defaults (margin, floor clearance).
STOCK_WORKSPACE = WorkspaceLimits.of(STOCK_LIMITS_DEG)


def random_joints(rng: np.random.Generator, n: int, shrink: float = 1.0) -> FloatArray:
    """``n`` configurations drawn uniformly inside a stock arm's ranges shrunk by ``shrink``
    about their middles."""
    middle = STOCK_LIMITS_DEG.mean(axis=1)
    half = (STOCK_LIMITS_DEG[:, 1] - STOCK_LIMITS_DEG[:, 0]) / 2 * shrink
    q: FloatArray = rng.uniform(middle - half, middle + half, (n, 5))
    return q
