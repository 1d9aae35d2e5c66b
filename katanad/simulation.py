"""Simulated measurements of a "true" arm, for tests, the paper reproduction and benchmarks.

The arm is commanded to joint angles; the motor holds within half an encoder count of them; the
encoder reports whole counts (docs/ARCHITECTURE.md §5: encodersPerCycle per joint), which is what the
daemon sees; the tracker measures the true tool point with Gaussian noise per axis.
"""

from __future__ import annotations

import numpy as np

from katanad.calibration.problem import Measurements
from katanad.kinematics.forward import forward_kinematics
from katanad.kinematics.model import FloatArray

#: Degrees per encoder count of joints 1..5 (360 / encodersPerCycle of the KNI katana6M180 table).
ENCODER_STEP_DEG: FloatArray = 360.0 / np.array([51200.0, 94976.0, 47488.0, 51200.0, 51200.0])


def simulate_measurements(
    q_commanded_deg: FloatArray,
    truth: FloatArray,
    rng: np.random.Generator,
    noise_mm: float = 0.01,
    quantise: bool = True,
) -> tuple[Measurements, FloatArray]:
    """Measurements as the daemon would record them, and the physical joint angles behind them."""
    q_true = np.array(q_commanded_deg, dtype=float)
    q_read = q_true.copy()
    if quantise:
        q_true = q_true + rng.uniform(-0.5, 0.5, q_true.shape) * ENCODER_STEP_DEG
        q_read = np.round(q_true / ENCODER_STEP_DEG) * ENCODER_STEP_DEG
    pose = forward_kinematics(q_true, truth)
    measured = pose.position + rng.normal(0.0, noise_mm, pose.position.shape)
    return Measurements(q_read, measured, pose.euler_zxz()), q_true
