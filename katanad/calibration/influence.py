"""Influence of each kinematic parameter on the tool position (paper section 3.1).

At every configuration each parameter alone is perturbed by +0.05 deg (angles) or +0.1 mm
(lengths) and the tool point's displacement is recorded: that is the parameter's influence
there. The influence vector k of a configuration divides each influence by the largest one at
that configuration, so the most influential parameter has k = 1. This is computed with the
actual finite perturbation, as the paper does, not the linearisation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from katanad.kinematics.forward import forward_kinematics
from katanad.kinematics.model import IS_ANGLE, N_PARAMETERS, NOMINAL, PARAMETER_NAMES, FloatArray

ANGLE_STEP_DEG = 0.05
LENGTH_STEP_MM = 0.1


@dataclass(frozen=True)
class Influence:
    """Per configuration (rows) and parameter (columns, in ``PARAMETER_NAMES`` order)."""

    displacement_mm: FloatArray  # (N, 23) tool-point displacement of the standard perturbation
    k: FloatArray  # (N, 23) displacement / the configuration's largest displacement

    @property
    def mean_mm(self) -> FloatArray:
        mean: FloatArray = self.displacement_mm.mean(axis=0)
        return mean

    @property
    def max_mm(self) -> FloatArray:
        peak: FloatArray = self.displacement_mm.max(axis=0)
        return peak

    def summary(self) -> dict[str, dict[str, float]]:
        """``{name: {"mean": mm, "max": mm}}`` as ``katanad influence --json`` prints it."""
        return {
            name: {"mean": float(m), "max": float(x)}
            for name, m, x in zip(PARAMETER_NAMES, self.mean_mm, self.max_mm, strict=True)
        }


def perturbation_steps() -> FloatArray:
    """The standard perturbation of each parameter: 0.05 deg or 0.1 mm."""
    steps: FloatArray = np.where(IS_ANGLE, ANGLE_STEP_DEG, LENGTH_STEP_MM)
    return steps


def influence(q_deg: FloatArray, params: FloatArray = NOMINAL) -> Influence:
    """Influence of every parameter at each configuration (all perturbations in one batch)."""
    q = np.atleast_2d(np.asarray(q_deg, dtype=float))
    n = q.shape[0]
    base = forward_kinematics(q, params).position
    # Batch (23 x N) configurations, each with one parameter perturbed.
    perturbed = np.broadcast_to(params, (N_PARAMETERS, N_PARAMETERS)) + np.diag(
        perturbation_steps()
    )
    per_config = np.repeat(perturbed, n, axis=0)
    moved = forward_kinematics(np.tile(q, (N_PARAMETERS, 1)), per_config).position
    displacement = np.linalg.norm(moved.reshape(N_PARAMETERS, n, 3) - base, axis=2).T
    largest = displacement.max(axis=1, keepdims=True)
    return Influence(displacement, displacement / np.where(largest > 0, largest, 1.0))
