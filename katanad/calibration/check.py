"""First contact with an arm: do the arm, the tracker and the model agree, before a campaign?

The arm stands at a start pose, then moves each joint alone by -step, +step and back; the
tracker sees the tool at every stop (``katanad.campaign.check`` measures them). From those
points, in the tracker's own frame:

- **registration**: the best rigid motion of the nominal model's tool points onto the measured
  ones (Kabsch), then refined together with the joint zeros and the tool length (``lm``, 11
  unknowns from 48 coordinates); its residual says whether the model describes the arm at all;
- **per joint**: the measured tool displacement from -step to +step against the nominal model's,
  in the base frame (over 90 deg apart: the joint turns the other way), and its **scale**: the
  length of that displacement over the model's (off 1 by more than ``ratio_tolerance``: a wrong
  encoder scale or gear). The model there is the nominal one with what the fit found beyond
  plausibility (a zero outside the band, a tool far off): those are where the arm really
  stands, while inside the band the fit would trade a joint's scale error for its neighbours'
  zeros (they move the tool alike over so few stops) and hide it. Not a fitted scale per
  joint, for the same reason, nor the angle of the arc through the three stops: over 10 deg the
  tracker's noise puts the circle's centre a few per cent off;
- **joint zeros** (theta2..theta5; joint 1's zero turns the whole arm about the vertical, which
  a free tracker placement takes up) and the **tool length** (d6): outside the plausibility band,
  or the tool far from the plan's, a wrong zero in the configuration or the wrong tool.

How the defaults were chosen (``CheckLimits``): a step of 5 deg moves the tool 10-40 mm; with
the tracker's noise (0.01 mm per frame) a Table 2 arm's scales are 1 within 0.5 %, and the
truth file's gear play (0.05 deg over the 10 deg turned) moves them by 0.5 % more
(``tests/test_check.py`` measures it), so 2 % is twice a sound arm's worst and well under the
smallest gear or scale error worth finding (5 %). The tracker placement reported is the nominal model's rigid fit: with
joint 1 moved only 5 deg, joint 2's zero and a turn of the placement about joint 2's axis
move the tool almost alike, so the fitted one trades a few tenths of a degree between them.
A joint zero beyond the model's own plausibility band (5 deg) is a configuration error, never a
calibration's to correct; 10 mm of tool length is beyond any attachment tolerance.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from katanad.calibration.least_squares import levenberg_marquardt
from katanad.calibration.problem import rotation_vector_matrix
from katanad.kinematics.forward import DEG, forward_kinematics, linearise
from katanad.kinematics.model import (
    INDEX,
    N_JOINTS,
    NOMINAL,
    PLAUSIBLE_ANGLE_DEG,
    FloatArray,
)

#: Under this fraction of frames seeing the target at standstill, the tracker cannot measure.
MIN_VISIBLE = 0.5


@dataclass(frozen=True)
class CheckLimits:
    """When the check fails (the defaults are explained in the module docstring)."""

    ratio_tolerance: float = 0.02
    reversed_deg: float = 90.0
    zero_band_deg: float = PLAUSIBLE_ANGLE_DEG
    tool_tolerance_mm: float = 10.0
    registration_limit_mm: float = 1.0
    noise_limit_mm: float = 0.05


@dataclass(frozen=True)
class Registration:
    """The tracker placement: ``p_tracker = rotation @ p_base + translation`` (mm), and how far
    the measured points lie from the model's after it (mm)."""

    rotation: FloatArray
    translation: FloatArray
    residual_rms_mm: float
    residual_max_mm: float


@dataclass(frozen=True)
class JointFinding:
    """One joint: the angle (deg) between its measured and predicted tool displacement, its
    fitted scale (turns per commanded degree; NaN if the fit failed), its fitted zero (deg; None
    where the placement takes it up), and what is wrong with it."""

    joint: int
    angle_deg: float
    scale: float
    zero_deg: float | None
    problems: tuple[str, ...]


@dataclass(frozen=True)
class CheckAnalysis:
    """Everything the check found."""

    nominal: Registration  # of the nominal model
    fitted: Registration  # with the fitted zeros and tool length
    joints: tuple[JointFinding, ...]
    tool_length_mm: float | None
    noise_mm: FloatArray  # per axis, at standstill
    problems: tuple[str, ...] = field(default=())

    @property
    def passed(self) -> bool:
        return not self.problems and all(not j.problems for j in self.joints)


def rigid_fit(model_mm: FloatArray, measured_mm: FloatArray) -> Registration:
    """The rotation and translation that best put ``model_mm`` (N, 3) onto ``measured_mm``."""
    a, b = np.asarray(model_mm, dtype=float), np.asarray(measured_mm, dtype=float)
    ca, cb = a.mean(axis=0), b.mean(axis=0)
    u, _, vt = np.linalg.svd((a - ca).T @ (b - cb))
    flip = np.diag([1.0, 1.0, float(np.sign(np.linalg.det(vt.T @ u.T)))])
    rotation = vt.T @ flip @ u.T
    translation = cb - rotation @ ca
    residual = np.linalg.norm(a @ rotation.T + translation - b, axis=1)
    return Registration(
        rotation, translation, float(np.sqrt((residual**2).mean())), float(residual.max())
    )


def _in_base(points_mm: FloatArray, registration: Registration) -> FloatArray:
    """Tracker-frame points in the base frame of ``registration``."""
    moved: FloatArray = (np.asarray(points_mm) - registration.translation) @ registration.rotation
    return moved


#: What the check fits besides the tracker placement: the zeros the placement leaves
#: observable (joint 1's turns the whole arm about the vertical, as a placement does) and the
#: tool length, with the placement 11 unknowns from the 48 coordinates of 16 stops.
_ZEROS = (1, 2, 3, 4)  # theta2..theta5 as indices of the joints 0..4
#: The model's parameters behind the fit's first five unknowns: the four zeros, the tool length.
_FITTED = [INDEX[f"theta{j + 1}"] for j in _ZEROS] + [INDEX["d6"]]


@dataclass(frozen=True)
class _Fitted:
    zeros_deg: FloatArray  # (5,), joint 1's 0
    tool_mm: float
    registration: Registration


def _fit(
    q: FloatArray, tracker_mm: FloatArray, start: Registration, planned_tool_mm: float
) -> _Fitted | None:
    """The joint zeros, tool length and placement that best put the model's tool on the
    measured points (lm); None if they do not converge (no arm like a Katana's)."""
    rotation0 = start.rotation

    def unpack(x: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        zeros = np.zeros(N_JOINTS)
        zeros[list(_ZEROS)] = x[:4]
        params = NOMINAL.copy()
        params[INDEX["d6"]] = x[4]
        rotation = rotation_vector_matrix(x[5:8])[0] @ rotation0
        translation = start.translation + x[8:11]
        return zeros, params, rotation, translation

    def residual(x: FloatArray) -> FloatArray:
        zeros, params, rotation, translation = unpack(x)
        tool = forward_kinematics(q + zeros, params).position
        out: FloatArray = (tool @ rotation.T + translation - tracker_mm).ravel()
        return out

    def jacobian(x: FloatArray) -> FloatArray:
        # Analytic, where a difference quotient would cost 11 more model evaluations a step
        # and be accurate to half the digits. The model's own Jacobian, turned into the
        # tracker's frame: a joint zero moves the tool as its joint does (theta_j's column),
        # the tool length as d6 does. A change of the placement's rotation vector r turns the
        # tracker-frame point p' = R(r) R0 p by -[p']x J_l(r) (J_l its left Jacobian, as for
        # problem.linearise_extended's base transform); its shift moves it one for one.
        zeros, params, rotation, _ = unpack(x)
        lin = linearise(q + zeros, params)
        moved = lin.pose.position @ rotation.T
        jac = np.empty((len(q), 3, 11))
        jac[:, :, :5] = np.einsum("ij,njk->nik", rotation, lin.jacobian[:, :, _FITTED])
        skew = np.zeros((len(q), 3, 3))
        skew[:, 0, 1], skew[:, 0, 2], skew[:, 1, 2] = -moved[:, 2], moved[:, 1], -moved[:, 0]
        skew = skew - np.swapaxes(skew, 1, 2)
        jac[:, :, 5:8] = -skew @ rotation_vector_matrix(x[5:8])[1] * DEG
        jac[:, :, 8:] = np.eye(3)
        return jac.reshape(-1, 11)

    x0 = np.zeros(11)
    x0[4] = planned_tool_mm
    fit = levenberg_marquardt(residual, x0, jacobian, max_nfev=2000)
    if not fit.success:
        return None
    zeros, params, rotation, translation = unpack(fit.x)
    tool = forward_kinematics(q + zeros, params).position
    distances = np.linalg.norm(tool @ rotation.T + translation - tracker_mm, axis=1)
    registration = Registration(
        rotation,
        translation,
        float(np.sqrt((distances**2).mean())),
        float(distances.max()),
    )
    return _Fitted(zeros, float(fit.x[4]), registration)


def _beyond_the_band(
    q: FloatArray, fitted: _Fitted | None, limits: CheckLimits, planned_tool_mm: float
) -> tuple[FloatArray, FloatArray]:
    """Joint angles and parameters of the nominal model with what ``fitted`` found outside the
    plausibility band: a joint zero beyond ``zero_band_deg``, a tool beyond the tolerance."""
    params = NOMINAL.copy()
    if fitted is None:
        return q, params
    if abs(fitted.tool_mm - planned_tool_mm) > limits.tool_tolerance_mm:
        params[INDEX["d6"]] = fitted.tool_mm
    zeros = np.where(np.abs(fitted.zeros_deg) > limits.zero_band_deg, fitted.zeros_deg, 0.0)
    joints: FloatArray = q + zeros
    return joints, params


def analyse(
    q_deg: FloatArray,
    tracker_mm: FloatArray,
    moved: FloatArray,
    step_deg: float,
    noise_mm: FloatArray,
    limits: CheckLimits | None = None,
    planned_tool_mm: float = float(NOMINAL[INDEX["d6"]]),
) -> CheckAnalysis:
    """The check of the stops ``q_deg`` (N, 5, the encoders' model angles; the first the start
    pose) and the tool the tracker saw there (N, 3, its frame): ``moved`` (N,) the joint (1..5)
    each stop moved from the start by ``step_deg`` in the sign of its value, 0 at the start
    pose and its returns."""
    limits = limits or CheckLimits()
    q = np.asarray(q_deg, dtype=float)
    nominal = rigid_fit(forward_kinematics(q, NOMINAL).position, tracker_mm)
    fitted = _fit(q, tracker_mm, nominal, planned_tool_mm)
    problems: list[str] = []
    if fitted is None:
        problems.append("the points do not fit a Katana's model even with free joint zeros")
    # The sense of a joint's motion against the nominal model and its placement (a fit with a
    # joint turning the wrong way is no reference for it); its amount against the fitted one's.
    seen = _in_base(tracker_mm, nominal)
    nominal_tool = forward_kinematics(q, NOMINAL).position
    fitted_tool = forward_kinematics(*_beyond_the_band(q, fitted, limits, planned_tool_mm)).position
    joints = []
    for joint in range(1, N_JOINTS + 1):
        minus = np.flatnonzero(moved == -joint)
        plus = np.flatnonzero(moved == joint)
        if not (len(minus) and len(plus)):
            raise ValueError(f"joint {joint}: the check needs its -step and +step stops")
        motion = seen[plus[0]] - seen[minus[0]]
        expected = nominal_tool[plus[0]] - nominal_tool[minus[0]]
        cosine = motion @ expected / (np.linalg.norm(motion) * np.linalg.norm(expected))
        angle = float(np.degrees(np.arccos(np.clip(cosine, -1.0, 1.0))))
        turned = np.linalg.norm(fitted_tool[plus[0]] - fitted_tool[minus[0]])
        scale = float(np.linalg.norm(motion) / turned)
        zero = None if fitted is None or joint == 1 else float(fitted.zeros_deg[joint - 1])
        joints.append(_judge(joint, angle, scale, zero, step_deg, limits))
    registration = nominal if fitted is None else fitted.registration
    tool = None if fitted is None else fitted.tool_mm
    if tool is not None and abs(tool - planned_tool_mm) > limits.tool_tolerance_mm:
        problems.append(
            f"the tool point is {tool:.1f} mm from the wrist, the plan's tool {planned_tool_mm:g} "
            f"mm (more than {limits.tool_tolerance_mm:g} mm off): the wrong tool, or the "
            "tracker watching another target"
        )
    if registration.residual_rms_mm > limits.registration_limit_mm:
        problems.append(
            f"the registration leaves {registration.residual_rms_mm:.2f} mm RMS (limit "
            f"{limits.registration_limit_mm:g} mm): the model does not describe this arm"
        )
    if any(j.angle_deg > limits.reversed_deg for j in joints):
        problems.append(
            "a joint turning the wrong way puts the arm elsewhere than the model says: put it "
            "right first, the other joints' figures follow from where the arm really stands"
        )
    noise = np.asarray(noise_mm, dtype=float)
    return CheckAnalysis(nominal, registration, tuple(joints), tool, noise, tuple(problems))


def tracker_problems(
    noise_mm: FloatArray, visible: float, limits: CheckLimits, rejected: str = ""
) -> list[str]:
    """What is wrong with the tracker watching the arm stand still: its noise per axis (mm;
    NaN where too few frames saw the target to tell) above the limit, or the target seen in
    under half the frames (``rejected``: why the tracker rejected the others). Either makes
    every other figure of the check meaningless, so the check ends there."""
    problems = []
    noise = float(np.max(noise_mm))
    if noise > limits.noise_limit_mm:
        problems.append(
            f"the tracker's noise at standstill is {noise:.3f} mm (limit "
            f"{limits.noise_limit_mm:g} mm): the target is loose, too far or badly seen"
        )
    if visible < MIN_VISIBLE:
        why = f" (the others rejected: {rejected})" if rejected else ""
        problems.append(
            f"the tracker saw the target in {visible:.0%} of the frames at standstill{why}: "
            "a noisy or loose target, markers hidden or out of the measuring volume, or the "
            "wrong tool definition"
        )
    return problems


def _judge(
    joint: int, angle: float, scale: float, zero: float | None, step: float, limits: CheckLimits
) -> JointFinding:
    problems = []
    if angle > limits.reversed_deg:
        problems.append(
            f"turns the wrong way (the tool moved {angle:.0f} deg from where the model moves "
            "it): the motor or its encoder is wired reversed, or rotationDirection is wrong"
        )
    elif np.isfinite(scale) and abs(scale - 1.0) > limits.ratio_tolerance:  # NaN: not fitted
        problems.append(
            f"turns {scale:.3f} times the angle commanded: a wrong encoder scale or gear "
            "(encodersPerCycle)"
        )
    if zero is not None and abs(zero) > limits.zero_band_deg:
        problems.append(
            f"its zero is {zero:+.2f} deg off (plausible: +- {limits.zero_band_deg:g} deg): a "
            "wrong angleOffset or encoderOffset, or the wrong stop found by homing"
        )
    return JointFinding(joint, angle, scale, zero, tuple(problems))
