"""``identify``: one entry point for the three methods, and the report every method gives.

Flow: the candidate parameters (the paper's 17 by default, optionally the six base-transform
parameters) go through the rank analysis at the arm's design geometry (dependencies there are
structural, and testing at a slightly-off estimate would only turn them into ill-conditioning);
the chosen method identifies the kept ones from the calibration poses; poses whose residual is
far beyond the others are reported as outliers and, if asked, removed and the fit repeated;
standard errors come from the final Jacobian (sigma^2 = SSR / (m - p)); the result is checked
on the held-out validation poses against the start parameters (the paper's Table 4).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from katanad.calibration.identifiability import DEFAULT_TOLERANCE, Identifiability, analyse
from katanad.calibration.methods import (
    Budget,
    BudgetExceededError,
    FitProgress,
    PaperOptions,
    solve_lm,
    solve_per_pose,
)
from katanad.calibration.problem import (
    BASE_NAMES,
    EXTENDED_NAMES,
    Measurements,
    extend,
    linearise_extended,
    predict,
    residuals,
)
from katanad.errors import FaultError, InputError
from katanad.kinematics.forward import (
    euler_zxz,
    rotation_angle,
    wrap_degrees,
    zxz_matrix,
)
from katanad.kinematics.model import (
    EFFECT_NAMES,
    N_PARAMETERS,
    NOMINAL,
    PAPER_PARAMETERS,
    PARAMETER_NAMES,
    FloatArray,
    effects_to_mapping,
    indices_of,
    parameters_to_mapping,
)

Method = Literal["lm", "standard", "influence"]
METHODS: tuple[Method, ...] = ("lm", "standard", "influence")


class IdentificationError(InputError):
    """The data cannot support the requested identification (too few poses, bad option)."""


class NoFitError(FaultError):
    """The identification ran and the data does not fit the model: ``lm`` exhausted its budget
    (the result then has none)."""


@dataclass(frozen=True)
class Options:
    """What to identify and how. Defaults: ``lm`` on the paper's 17, surveyed base."""

    method: Method = "lm"
    candidates: tuple[str, ...] = PAPER_PARAMETERS
    identify_base: bool = False
    rank_tolerance: float = DEFAULT_TOLERANCE
    paper: PaperOptions = field(default_factory=PaperOptions)
    reject_outliers: bool = False
    outlier_factor: float = 5.0  # x the median pose residual
    outlier_floor_mm: float = 0.05  # never flag a pose below this residual
    #: Joint effects to identify with the geometry (``compliance2``, ``backlash1``, ...; lm
    #: only): the measurements must carry their torques and approach directions.
    joint_effects: tuple[str, ...] = ()
    #: What ``lm`` may spend, and whom it tells how far it is.
    budget: Budget = field(default_factory=Budget)
    progress: FitProgress | None = None


@dataclass(frozen=True)
class Outlier:
    pose_id: str
    residual_mm: float


@dataclass(frozen=True)
class CalibrationResult:
    method: Method
    vector: FloatArray  # the 39-vector: 23 parameters, the base transform, the joint effects
    identifiability: Identifiability
    std_errors: dict[str, float]
    calibration_poses: int
    calibration_error: dict[str, dict[str, float]]  # mean errors before/after on the fit poses
    validation: dict[str, Any] | None
    outliers: list[Outlier]
    rejected: list[str]
    iterations: int

    @property
    def parameters(self) -> FloatArray:
        params: FloatArray = self.vector[:N_PARAMETERS]
        return params

    @property
    def base(self) -> FloatArray:
        base: FloatArray = self.vector[N_PARAMETERS : N_PARAMETERS + len(BASE_NAMES)]
        return base

    @property
    def effects(self) -> FloatArray:
        """The identified joint effects (10,): compliances (deg per N·m), then backlashes
        (deg); zero where not identified."""
        start = N_PARAMETERS + len(BASE_NAMES)
        effects: FloatArray = self.vector[start : start + len(EFFECT_NAMES)]
        return effects

    @property
    def joint_effects(self) -> dict[str, float]:
        """``effects`` by name."""
        return effects_to_mapping(self.effects)

    def to_json(self) -> dict[str, Any]:
        """The ``katanad calibrate --json`` object (docs/ARCHITECTURE.md §4, plus extra keys)."""
        report: dict[str, Any] = {
            "method": self.method,
            "parameters": parameters_to_mapping(self.parameters),
            "identified": [n for n in self.identifiability.identified if n in PARAMETER_NAMES],
            "fixed": [n for n in PARAMETER_NAMES if n not in self.identifiability.identified],
            "std_errors": self.std_errors,
            "validation": self.validation,
            "observability": self.identifiability.observability(),
            "dependencies": [
                {"parameter": d.name, "partners": d.partners, "why": d.describe()}
                for d in self.identifiability.dependencies
            ],
            "calibration": {"poses": self.calibration_poses, **self.calibration_error},
            "outliers": [
                {"pose_id": o.pose_id, "residual_mm": o.residual_mm} for o in self.outliers
            ],
            "rejected": self.rejected,
            "iterations": self.iterations,
        }
        effects = [n for n in self.identifiability.identified if n in EFFECT_NAMES]
        if effects:
            report["joint_effects"] = {n: self.joint_effects[n] for n in effects}
        base_identified = [n for n in self.identifiability.identified if n in BASE_NAMES]
        if base_identified:
            report["base_transform"] = dict(zip(BASE_NAMES, map(float, self.base), strict=True))
        return report


def pose_errors(data: Measurements, x: FloatArray) -> dict[str, float]:
    """Mean absolute errors over the poses: |dX| |dY| |dZ| |dP| (mm), and ZXZ angles if measured."""
    modelled = predict(data.q_deg, x, data.effects)
    error = data.position_mm - modelled.position
    out = {
        "dx": float(np.abs(error[:, 0]).mean()),
        "dy": float(np.abs(error[:, 1]).mean()),
        "dz": float(np.abs(error[:, 2]).mean()),
        "dp": float(np.linalg.norm(error, axis=1).mean()),
    }
    if data.orientation_deg is not None:
        rotation = modelled.rotation
        angle = np.abs(wrap_degrees(data.orientation_deg - euler_zxz(rotation))).mean(axis=0)
        out.update({"dphi": float(angle[0]), "dtheta": float(angle[1]), "dpsi": float(angle[2])})
        # ZXZ differences blow up near theta = 0; the rotation angle between the two does not.
        out["drot"] = float(rotation_angle(zxz_matrix(data.orientation_deg), rotation).mean())
    return out


def _candidate_indices(options: Options) -> list[str]:
    names = list(options.candidates)
    indices_of(names)  # refuses unknown names
    if options.identify_base:
        if options.method != "lm":
            raise IdentificationError(
                "base-transform identification is available with method lm only"
            )
        names += list(BASE_NAMES)
    unknown = sorted(set(options.joint_effects) - set(EFFECT_NAMES))
    if unknown:
        raise IdentificationError(f"unknown joint effect(s): {', '.join(unknown)}")
    if options.joint_effects and options.method != "lm":
        raise IdentificationError("compliance and backlash are identified with method lm only")
    return names + list(options.joint_effects)


def _std_errors(data: Measurements, x: FloatArray, free: list[int]) -> dict[str, float]:
    """Standard errors of the identified parameters from sigma^2 (J^T J)^-1."""
    _, jac = linearise_extended(data.q_deg, x, data.effects)
    j = jac[:, :, free].reshape(-1, len(free))
    ssr = float(np.sum(residuals(data, x) ** 2))
    dof = j.shape[0] - j.shape[1]
    covariance = ssr / dof * np.linalg.pinv(j.T @ j)
    return {
        EXTENDED_NAMES[i]: float(np.sqrt(max(covariance[k, k], 0.0))) for k, i in enumerate(free)
    }


def _outliers(data: Measurements, x: FloatArray, options: Options) -> list[Outlier]:
    norm = np.linalg.norm(residuals(data, x), axis=1)
    limit = max(options.outlier_factor * float(np.median(norm)), options.outlier_floor_mm)
    return [Outlier(data.pose_id[i], float(norm[i])) for i in np.flatnonzero(norm > limit)]


#: No measured tool point lies this far from the arm's base: the Katana 450 reaches about 0.7 m,
#: and a tracker placed anywhere in a lab room measures within a few metres. Beyond it the data
#: is in other units (m, um) or another frame, or garbage, and no identification is meaningful.
MAX_DISTANCE_MM = 5000.0


def _check_support(data: Measurements, names: list[str]) -> None:
    """Refuse poses that cannot support an identification of ``names``: too few of them, too few
    distinct joint configurations (repeating a pose adds no information about the geometry),
    or tool points no arm could reach."""
    needed = len(names) // 3 + 1  # each pose gives 3 equations
    if len(data) < needed:
        raise IdentificationError(
            f"fewer poses than parameters: {len(data)} calibration pose(s) give "
            f"{3 * len(data)} equations for {len(names)} candidate parameters; "
            f"need at least {needed} poses"
        )
    distinct = len(np.unique(np.round(data.q_deg, 6), axis=0))
    if distinct < needed:
        raise IdentificationError(
            f"too little spread: the {len(data)} calibration poses hold only {distinct} distinct "
            f"joint configuration(s); {len(names)} candidate parameters need at least {needed} "
            "(repeated poses measure the same point again, not the geometry)"
        )
    _check_reach(data)


def _check_reach(data: Measurements) -> None:
    if not len(data):
        return
    # max |coordinate| first: the norm of 1e300 would overflow to inf with a numpy warning.
    far = int(np.argmax(np.abs(data.position_mm).max(axis=1)))
    distance = float(np.abs(data.position_mm[far]).max())
    if distance > MAX_DISTANCE_MM:
        raise IdentificationError(
            f"pose {data.pose_id[far]}: a tool point coordinate is {distance:.4g} mm from the "
            f"base, beyond any reach ({MAX_DISTANCE_MM:g} mm): positions must be in mm in the "
            "robot's base frame"
        )


def identify(
    calibration: Measurements,
    validation: Measurements | None = None,
    options: Options | None = None,
    start: FloatArray = NOMINAL,
    start_effects: FloatArray | None = None,
) -> CalibrationResult:
    """Identify the parameter errors from ``calibration`` poses; check on ``validation``.

    The model before is ``start`` with the joint effects ``start_effects`` (zero if None):
    the "before" errors are its, the solver starts from it, and what is not identified keeps
    its value (a geometric calibration of an arm that holds joint effects identifies the
    geometry with them in the model)."""
    options = options or Options()
    if options.method not in METHODS:
        raise IdentificationError(
            f"unknown method {options.method!r}; expected one of {', '.join(METHODS)}"
        )
    names = _candidate_indices(options)
    if validation is not None:
        _check_reach(validation)
    x0 = extend(np.asarray(start, dtype=float), effects=start_effects)
    data = calibration
    rejected: list[str] = []
    while True:
        _check_support(data, names)
        _, design_jac = linearise_extended(data.q_deg, extend(NOMINAL), data.effects)
        columns = [EXTENDED_NAMES.index(n) for n in names]
        analysis = analyse(
            design_jac[:, :, columns].reshape(-1, len(columns)),
            names,
            len(data),
            options.rank_tolerance,
        )
        free = np.array([EXTENDED_NAMES.index(n) for n in analysis.identified], dtype=np.intp)
        if options.method == "lm":
            try:
                x, iterations = solve_lm(data, x0, free, options.budget, options.progress)
            except BudgetExceededError as exc:
                raise NoFitError(f"these measurements do not fit a Katana 450: {exc}") from None
        else:
            weighted = options.method == "influence"
            x, iterations = solve_per_pose(data, x0, free, weighted, options.paper)
        outliers = _outliers(data, x, options)
        if not (options.reject_outliers and outliers):
            break
        rejected += [o.pose_id for o in outliers]
        keep = ~np.isin(np.asarray(data.pose_id, dtype=object), [o.pose_id for o in outliers])
        data = data.subset(keep)

    validation_report = None
    if validation is not None and len(validation):
        validation_report = {
            "poses": len(validation),
            "before": pose_errors(validation, x0),
            "after": pose_errors(validation, x),
        }
    return CalibrationResult(
        method=options.method,
        vector=x,
        identifiability=analysis,
        std_errors=_std_errors(data, x, list(free)),
        calibration_poses=len(data),
        calibration_error={"before": pose_errors(data, x0), "after": pose_errors(data, x)},
        validation=validation_report,
        outliers=outliers,
        rejected=rejected,
        iterations=iterations,
    )
