"""The three identification methods, on the 29-vector of ``problem.py``.

Each takes the calibration measurements, the start vector and the indices of the parameters to
identify (the identifiable subset, found by ``identifiability.analyse``) and returns the
identified vector and the number of iterations it took.

``lm``: one global least-squares problem over all poses, Levenberg-Marquardt (MINPACK's, in
``least_squares.py``) with the analytic Jacobian and column scaling.

``standard`` (paper eq. 6) and ``influence`` (paper eqs. 7-8): every pose gets its own copy of the
parameters and is iterated on its own until its position error is below the tracker's
resolution (``tolerance_mm``) or ``max_iterations``: ``dE = J^T (J J^T)^-1 dP`` (the minimum-norm
correction, via the pseudo-inverse), and for ``influence`` ``dE = C k * J^T (J J^T)^-1 dP`` with
the pose's influence vector k, so at each pose the correction goes preferentially to the
parameters that matter there. All poses iterate together as one batch. The per-pose sets are
then combined into one (``combine``: the element-wise ``mean``, or ``median``), which the paper
calls the set that best fits all poses. ``passes`` > 1 restarts every pose from the combined
set; each pass is one Cimmino-style sweep, so many passes tend to the least-squares solution.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from katanad.calibration.influence import influence
from katanad.calibration.least_squares import levenberg_marquardt
from katanad.calibration.problem import Measurements, linearise_extended
from katanad.kinematics.model import N_PARAMETERS, FloatArray

Indices = NDArray[np.intp]
#: Told, after each evaluation of the model over all poses, how many there have been and the
#: mean tool position error (mm) at that one.
FitProgress = Callable[[int, float], None]


@dataclass(frozen=True)
class Budget:
    """How much ``lm`` may spend: evaluations of the model over all poses and seconds. A real
    Katana's data converges in 5-10 evaluations (the demo's 118 poses: 5); data that is not a
    Katana's wanders for hundreds, and 200 000 rows take over a second per evaluation."""

    max_evaluations: int = 100
    time_s: float = 60.0


class BudgetExceededError(Exception):
    """The fit was stopped at its budget, with how far it got."""

    def __init__(self, evaluations: int, seconds: float, mean_error_mm: float) -> None:
        super().__init__(
            f"the fit did not converge within its budget ({evaluations} evaluations, "
            f"{seconds:.0f} s); the mean tool position error was still {mean_error_mm:.3g} mm"
        )
        self.mean_error_mm = mean_error_mm


@dataclass(frozen=True)
class PaperOptions:
    """Options of the paper's per-pose methods (defaults follow the paper)."""

    tolerance_mm: float = 0.01
    max_iterations: int = 500
    gain: float = 0.5  # the paper's C < 1, influence method only
    passes: int = 1
    combine: Literal["mean", "median"] = "mean"


def solve_lm(
    data: Measurements,
    start: FloatArray,
    free: Indices,
    budget: Budget | None = None,
    progress: FitProgress | None = None,
) -> tuple[FloatArray, int]:
    """Global Levenberg-Marquardt over all poses; returns the vector and function evaluations.
    ``BudgetExceededError`` if it has not converged within ``budget`` (default ``Budget()``)."""
    budget = budget or Budget()
    cache: dict[bytes, tuple[FloatArray, FloatArray]] = {}
    started = time.monotonic()
    evaluations = 0

    def full(sub: FloatArray) -> FloatArray:
        x = start.copy()
        x[free] = sub
        return x

    def evaluate(sub: FloatArray) -> tuple[FloatArray, FloatArray]:
        nonlocal evaluations
        key = sub.tobytes()
        if key not in cache:
            cache.clear()
            position, jac = linearise_extended(data.q_deg, full(sub), data.effects)
            error = position - data.position_mm
            cache[key] = (error.ravel(), jac[:, :, free].reshape(-1, free.size))
            evaluations += 1
            mean = float(np.linalg.norm(error, axis=1).mean())
            if progress is not None:
                progress(evaluations, mean)
            elapsed = time.monotonic() - started
            if evaluations >= budget.max_evaluations or elapsed > budget.time_s:
                raise BudgetExceededError(evaluations, elapsed, mean)
        return cache[key]

    fit = levenberg_marquardt(
        lambda s: evaluate(s)[0],
        start[free],
        lambda s: evaluate(s)[1],
        xtol=1e-12,
        ftol=1e-12,
        gtol=1e-12,
    )
    return full(fit.x), fit.nfev


def solve_per_pose(
    data: Measurements,
    start: FloatArray,
    free: Indices,
    weighted: bool,
    options: PaperOptions,
) -> tuple[FloatArray, int]:
    """The paper's per-pose iteration, ``standard`` (weighted False) or ``influence``."""
    x = start.copy()
    iterations = 0
    n = len(data)
    for _ in range(options.passes):
        per_pose = np.tile(x, (n, 1))
        gain, weights = 1.0, np.ones((n, free.size))
        if weighted:
            # Each pose's influence vector k (relative to its most influential parameter of all
            # 23, docs/ARCHITECTURE.md §3) at this pass's start, for the parameters identified.
            weights = influence(data.q_deg, x[:N_PARAMETERS]).k[:, free[free < N_PARAMETERS]]
            gain = options.gain
        active = np.ones(n, dtype=bool)
        for _ in range(options.max_iterations):
            effects = None if data.effects is None else data.effects.subset(active)
            position, jac = linearise_extended(data.q_deg[active], per_pose[active], effects)
            error = data.position_mm[active] - position
            converged = np.linalg.norm(error, axis=1) < options.tolerance_mm
            rows = np.flatnonzero(active)[~converged]
            active[np.flatnonzero(active)[converged]] = False
            if rows.size == 0:
                break
            j = jac[~converged][:, :, free]
            step = (np.linalg.pinv(j) @ error[~converged][..., None])[..., 0]
            per_pose[rows[:, None], free] += gain * weights[rows] * step
            iterations += 1
        combine = np.median if options.combine == "median" else np.mean
        x = x.copy()
        x[free] = combine(per_pose[:, free], axis=0)
    return x, iterations
