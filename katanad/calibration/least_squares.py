"""Nonlinear least squares by Levenberg-Marquardt, in numpy: what katanad's fits need of
``scipy.optimize.least_squares(method="lm", x_scale="jac")``, without the third of a second
of CPU and more that importing ``scipy.optimize`` costs every process that identifies or checks
an arm (every campaign does both).

The algorithm is MINPACK's ``lmder`` (Moré, "The Levenberg-Marquardt algorithm: implementation
and theory", 1978; MINPACK-1 user guide, ANL-80-74), the one scipy's ``"lm"`` wraps, so a fit
takes the same steps to the same answer as it did there (to rounding, which can move the end of
a fit to 1e-12 by an evaluation; ``tests/test_least_squares.py``):

- **a trust region** in the scaled parameters: each step minimises ``||f + J p||`` within
  ``||D p|| <= delta``, which is the damped step ``(J^T J + lam D^2) p = -J^T f`` for the
  ``lam`` whose step just reaches the region's edge (``_damped_step``, MINPACK's ``lmpar``).
  ``delta`` grows when the linear model predicted the actual reduction well and shrinks when it
  did not; the damping follows it, so it adapts to the problem rather than to a fixed schedule;
- **Marquardt's scaling** ``D``: each parameter's Jacobian column norm, the largest met so far
  (``x_scale="jac"``, MINPACK's mode 1), so the path does not depend on the parameters' units
  (millimetres next to degrees here);
- **the damped step by QR** of ``[J; sqrt(lam) D]``, never through ``J^T J``, which would square
  the condition number: ``J = Q R`` once per Jacobian, then per trial ``lam`` the small
  ``(2n, n)`` system ``[R; sqrt(lam) D]``, which has the same least-squares solution (``Q`` is
  orthogonal) at O(n^3) rather than O(m n^2) per trial;
- **MINPACK's stopping tests**: ``ftol``, the actual and the predicted relative reduction of the
  sum of squares both at most ``ftol``; ``xtol``, the trust region's radius at most
  ``xtol * ||D x||``; ``gtol``, the largest cosine between ``f`` and a column of ``J`` at most
  ``gtol``; or ``max_nfev`` residual evaluations spent without any of those (not a success).

Unlike MINPACK the QR does not pivot columns (numpy's cannot): in exact arithmetic the steps are
the same as long as the Jacobian has full rank, and katanad's fits identify only the parameters
the data can tell apart, so theirs do. Where a Jacobian is singular (a zero column, say) the
Gauss-Newton step is the least-squares solution of least norm, where MINPACK takes the basic one
its pivoting gives; the damped steps are the same. The tolerances must be at least machine
epsilon, as scipy requires: that makes MINPACK's "tolerance too small" exits (its info 6-8)
unreachable, so they are left out.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from katanad.kinematics.model import FloatArray

Residuals = Callable[[FloatArray], FloatArray]
Jacobian = Callable[[FloatArray], FloatArray]

EPS = float(np.finfo(float).eps)
#: MINPACK's ``dwarf``, the smallest positive float: the floor of a damping it must keep positive.
_TINY = float(np.finfo(float).tiny)
#: The first trust region is this times ``||D x0||`` (or this, at x0 = 0): scipy's ``factor``.
_FIRST_REGION = 100.0
#: A step is taken when the sum of squares fell by at least this share of what was predicted.
_ACCEPT = 1e-4

#: scipy's termination codes and messages (``OptimizeResult.status``), MINPACK's info 1-5.
MAX_NFEV, GTOL, FTOL, XTOL, FTOL_AND_XTOL = 0, 1, 2, 3, 4
MESSAGES = {
    MAX_NFEV: "The maximum number of function evaluations is exceeded.",
    GTOL: "`gtol` termination condition is satisfied.",
    FTOL: "`ftol` termination condition is satisfied.",
    XTOL: "`xtol` termination condition is satisfied.",
    FTOL_AND_XTOL: "Both `ftol` and `xtol` termination conditions are satisfied.",
}


@dataclass(frozen=True)
class LeastSquaresResult:
    """Where a fit ended: the solution ``x``, its residuals ``fun`` and ``cost`` (half their sum
    of squares, as scipy's), the evaluations of the residuals and of the Jacobian it took, and
    why it stopped (``status``, scipy's codes: 0 out of evaluations, 1-4 converged)."""

    x: FloatArray
    cost: float
    fun: FloatArray
    nfev: int
    njev: int
    status: int

    @property
    def success(self) -> bool:
        return self.status > 0

    @property
    def message(self) -> str:
        return MESSAGES[self.status]


def levenberg_marquardt(
    fun: Residuals,
    x0: FloatArray,
    jac: Jacobian,
    *,
    ftol: float = 1e-8,
    xtol: float = 1e-8,
    gtol: float = 1e-8,
    max_nfev: int | None = None,
) -> LeastSquaresResult:
    """Minimise ``||fun(x)||^2`` from ``x0``: ``fun`` gives the residuals (m,), ``jac`` their
    Jacobian (m, n), m >= n. ``jac`` is called only at points where ``fun`` was called last (the
    start and each accepted step), so a caller that computes both together can cache one point.
    ``max_nfev`` (default 100 n, scipy's) bounds the calls of ``fun``."""
    x = np.array(x0, dtype=float)  # a copy: the caller's x0 stays as it was
    n = x.size
    for name, tol in (("ftol", ftol), ("xtol", xtol), ("gtol", gtol)):
        if not tol >= EPS:
            raise ValueError(f"{name} must be at least machine epsilon ({EPS:.2e}), got {tol}")
    budget = 100 * n if max_nfev is None else max_nfev
    f = np.asarray(fun(x), dtype=float)
    if f.ndim != 1 or f.size < n:
        raise ValueError(f"need a 1-d array of at least {n} residuals, got shape {f.shape}")
    if not np.all(np.isfinite(f)):
        raise ValueError("the residuals are not finite at the start")
    nfev, njev = 1, 0
    fnorm = float(np.linalg.norm(f))
    scale = np.empty(0)
    delta = xnorm = par = 0.0
    first = True  # no step taken yet: the first region is also shrunk to the first step

    def result(status: int) -> LeastSquaresResult:
        return LeastSquaresResult(x, 0.5 * float(f @ f), f, nfev, njev, status)

    while True:
        j = np.asarray(jac(x), dtype=float)
        njev += 1
        if j.shape != (f.size, n):
            raise ValueError(f"the Jacobian's shape is {j.shape}, expected {(f.size, n)}")
        column_norms = np.linalg.norm(j, axis=0)
        q, r = np.linalg.qr(j)
        qtf = q.T @ f
        if njev == 1:
            scale = np.where(column_norms == 0.0, 1.0, column_norms)
            xnorm = float(np.linalg.norm(scale * x))
            delta = _FIRST_REGION * xnorm if xnorm else _FIRST_REGION
        if _gradient_cosine(r, qtf, fnorm, column_norms) <= gtol:
            return result(GTOL)
        scale = np.maximum(scale, column_norms)
        while True:  # until a step is taken (or a stopping test is met)
            par, gauss_newton = _damped_step(r, scale, qtf, delta, par)
            step = -gauss_newton
            trial = x + step
            pnorm = float(np.linalg.norm(scale * step))
            if first:
                delta = min(delta, pnorm)
            f_trial = np.asarray(fun(trial), dtype=float)
            nfev += 1
            fnorm_trial = float(np.linalg.norm(f_trial))
            # Reductions relative to ||f||^2: the actual one (-1 if the norm grew tenfold or is
            # not finite: the comparison is False for NaN), and the linear model's prediction.
            actual = 1.0 - (fnorm_trial / fnorm) ** 2 if 0.1 * fnorm_trial < fnorm else -1.0
            linear = float(np.linalg.norm(r @ step)) / fnorm
            damping = np.sqrt(par) * pnorm / fnorm
            predicted = linear**2 + 2.0 * damping**2
            directional = -(linear**2 + damping**2)
            ratio = actual / predicted if predicted != 0.0 else 0.0
            if ratio <= 0.25:
                # The model was poor: shrink the region by a half or, where the sum of squares
                # grew, to the minimum of the quadratic through what was seen along the step;
                # by a tenth at most.
                shrink = 0.5 if actual >= 0.0 else 0.5 * directional / (directional + 0.5 * actual)
                if 0.1 * fnorm_trial >= fnorm or shrink < 0.1:
                    shrink = 0.1
                delta = shrink * min(delta, pnorm / 0.1)
                par /= shrink
            elif par == 0.0 or ratio >= 0.75:  # the model was good: a region twice the step
                delta = pnorm / 0.5
                par *= 0.5
            taken = ratio >= _ACCEPT
            if taken:
                x, f, fnorm = trial, f_trial, fnorm_trial
                xnorm = float(np.linalg.norm(scale * x))
                first = False
            reduced = abs(actual) <= ftol and predicted <= ftol and 0.5 * ratio <= 1.0
            small = delta <= xtol * xnorm
            if reduced or small:
                return result(FTOL_AND_XTOL if reduced and small else FTOL if reduced else XTOL)
            if nfev >= budget:
                return result(MAX_NFEV)
            if taken:
                break


def _gradient_cosine(
    r: FloatArray, qtf: FloatArray, fnorm: float, column_norms: FloatArray
) -> float:
    """The largest |cosine| between the residuals and a (non-zero) column of the Jacobian: 0 at
    a stationary point. ``J^T f = R^T Q^T f``, the cheaper product."""
    if fnorm == 0.0:
        return 0.0
    nonzero = column_norms != 0.0
    if not nonzero.any():
        return 0.0
    cosines = np.abs(r.T @ qtf)[nonzero] / (fnorm * column_norms[nonzero])
    return float(cosines.max())


def _damped_step(
    r: FloatArray, scale: FloatArray, qtf: FloatArray, delta: float, par: float
) -> tuple[float, FloatArray]:
    """MINPACK's ``lmpar``: the damping ``lam`` and the p that minimises
    ``||R p - Q^T f||^2 + lam ||D p||^2``, with ``lam = 0`` if the Gauss-Newton step already
    lies within 1.1 ``delta``, else ``||D p||`` within a tenth of ``delta`` (or as the tenth
    trial left it). ``phi(lam) = ||D p(lam)|| - delta`` falls as ``lam`` grows: Newton's method
    on it from the last step's ``par``, inside bounds that tighten as it goes. The step is -p."""
    full_rank = bool(np.all(np.diagonal(r) != 0.0))
    # The Gauss-Newton step; where R is singular, the least-squares one of least norm.
    p = _solve(r, qtf) if full_rank else _least_norm(r, qtf)
    dp = scale * p
    dxnorm = float(np.linalg.norm(dp))
    fp = dxnorm - delta
    if fp <= 0.1 * delta:
        return 0.0, p
    # The bounds: phi's Newton step from 0 is a lower one when R has full rank; an upper one
    # is ||D^-1 J^T f|| / delta, where the step's length is below delta whatever J's rank.
    low = 0.0
    if full_rank:
        y = _solve(r.T, scale * dp / dxnorm)
        low = fp / delta / float(y @ y)
    gnorm = float(np.linalg.norm(r.T @ qtf / scale))
    high = gnorm / delta
    if high == 0.0:
        high = _TINY / min(delta, 0.1)
    par = min(max(par, low), high)
    if par == 0.0:
        par = gnorm / dxnorm
    for trial in range(1, 11):
        if par == 0.0:
            par = max(_TINY, 0.001 * high)
        p, s = _augmented_solve(r, np.sqrt(par) * scale, qtf)
        dp = scale * p
        dxnorm = float(np.linalg.norm(dp))
        previous, fp = fp, dxnorm - delta
        # Close enough; or, with no lower bound, phi negative and no longer growing (the
        # Gauss-Newton step was too long but the damped one is already inside); or ten tries.
        if abs(fp) <= 0.1 * delta or (low == 0.0 and fp <= previous < 0.0) or trial == 10:
            break
        # Newton's correction, phi'(lam) from the factor S of R^T R + lam D^2 = S^T S.
        y = _solve(s.T, scale * dp / dxnorm)
        correction = fp / delta / float(y @ y)
        if fp > 0.0:
            low = max(low, par)
        elif fp < 0.0:
            high = min(high, par)
        par = max(low, par + correction)
    return par, p


def _augmented_solve(
    r: FloatArray, damping: FloatArray, qtf: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """The least-squares solution p of ``[R; diag(damping)] p = [Q^T f; 0]`` and the triangular
    factor S of that matrix (``S^T S = R^T R + diag(damping)^2``), by QR (MINPACK's qrsolv does
    the same with Givens rotations)."""
    q, s = np.linalg.qr(np.vstack([r, np.diag(damping)]))
    p = _solve(s, q[: r.shape[0]].T @ qtf)  # the right-hand side's lower half is zero
    return p, s


def _solve(triangular: FloatArray, b: FloatArray) -> FloatArray:
    """``triangular^-1 b``. numpy has no triangular solver (scipy.linalg has); an LU of these
    n x n matrices (n <= 39) takes microseconds, and on an upper triangular one it pivots no row,
    so it is the back substitution."""
    return np.asarray(np.linalg.solve(triangular, b), dtype=np.float64)


def _least_norm(r: FloatArray, b: FloatArray) -> FloatArray:
    """The least-squares solution of least norm of ``r x = b`` (r singular)."""
    return np.asarray(np.linalg.lstsq(r, b, rcond=None)[0], dtype=np.float64)
