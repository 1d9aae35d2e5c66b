"""Verification: command fresh Cartesian targets through IK with a model, measure where the tool
went, and report the achieved accuracy; the same targets with the old model give the figure to
compare. This is the number a lab cares about: how well the arm reaches a commanded point.
"""

from __future__ import annotations

import threading
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from katanad.calibration.problem import JointEffectModel
from katanad.campaign.hardware import (
    Hardware,
    arrival_directions,
    commandable,
    move_to_pose,
    settle,
)
from katanad.campaign.measurements import plan_loads
from katanad.campaign.stop import StopRequested
from katanad.drivers.tracker import (
    InsufficientFramesError,
    PoseSample,
    TrackerError,
    sample_pose,
)
from katanad.errors import FaultError
from katanad.kinematics.inverse import inverse_kinematics
from katanad.kinematics.model import ArmModel, FloatArray
from katanad.payloads import verification_pose
from katanad.plan import Plan, SamplingPlan
from katanad.poses.iso9283 import cube_poses, largest_cube
from katanad.poses.sequence import sequence_poses
from katanad.recording.writer import CampaignRecorder


@dataclass(frozen=True)
class Targets:
    """Cartesian targets (N, 3) in mm with the wrist pitch and roll to reach them with."""

    position_mm: FloatArray
    pitch_deg: FloatArray
    roll_deg: FloatArray


@dataclass(frozen=True)
class Verification:
    """Per model name: the position error (mm) at each target reached. A stop request ends a
    verification with StopRequested, so a Verification is always complete."""

    errors_mm: dict[str, FloatArray]

    def mean(self, model: str) -> float:
        return float(self.errors_mm[model].mean())

    def worse(self, model: str, than: str) -> bool:
        """Whether ``model`` missed the targets by more than ``than`` beyond the measurement's
        own scatter: the mean of the paired differences (the same targets, in the same order)
        above three standard errors of it. Two models at the verification floor (the servo's
        settling and the tracker's noise, some 0.07 mm) differ by a few micrometres either way
        from one run to the next; that is not a worse model."""
        d = self.errors_mm[model] - self.errors_mm[than]
        spread = 3.0 * float(d.std(ddof=1)) / np.sqrt(d.size) if d.size > 1 else 0.0
        return float(d.mean()) > spread

    def summary(self) -> str:
        parts = [
            f"{name}: mean {e.mean():.4f} mm, max {e.max():.4f} mm"
            for name, e in self.errors_mm.items()
        ]
        return (
            f"verification over {len(next(iter(self.errors_mm.values()), []))} targets: "
            + "; ".join(parts)
        )

    def to_json(self) -> dict[str, dict[str, float]]:
        return {
            name: {
                "targets": int(e.size),
                "mean_mm": float(e.mean()),
                "max_mm": float(e.max()),
                "rms_mm": float(np.sqrt((e**2).mean())),
            }
            for name, e in self.errors_mm.items()
        }


def measure_pose(
    hw: Hardware,
    sampling: SamplingPlan,
    stop: threading.Event | None,
    what: str = "verification: a target",
) -> PoseSample:
    """The tool where the arm stands, re-sampled as an acquisition pose is (the same criteria,
    retries and spread limit: ``SamplingPlan``); a pose that cannot be measured in the end is
    a fault, ``what`` naming it."""
    criteria = sampling.criteria()
    cancelled = None if stop is None else stop.is_set
    failure = ""
    for _ in range(sampling.retries + 1):
        try:
            sample = sample_pose(hw.tracker, hw.base, criteria, cancelled)
        except (InsufficientFramesError, TrackerError) as exc:
            if stop is not None and stop.is_set():
                raise StopRequested from None
            failure = str(exc)
            continue
        spread = sampling.too_spread(sample)
        if spread is None:
            return sample
        failure = spread
    raise FaultError(f"{what} could not be measured in {sampling.retries + 1} attempts: {failure}")


def verification_targets(count: int, seed: int, plan: Plan, limits_deg: FloatArray) -> Targets:
    """Fresh targets in the plan's cube on an arm with joint limits ``limits_deg``, independent
    of the measurement poses (own seed)."""
    limits = plan.poses.workspace(limits_deg)
    poses = cube_poses(limits, count, seed, largest_cube(limits))
    return Targets(poses.targets_mm, poses.q_deg[:, 1:4].sum(axis=1), poses.q_deg[:, 4])


def verify(
    hw: Hardware,
    targets: Targets,
    models: Mapping[str, ArmModel],
    plan: Plan,
    rec: CampaignRecorder | None = None,
    stop: threading.Event | None = None,
) -> Verification:
    """Reach every target with each model in turn (same order), measure, return the errors.

    Only targets every model can reach inside the joint limits are used, so the comparison is
    on the same points. A model with joint effects commands the motor angles that put the
    joints where IK wants them: its compliance under the plan's loads and its play, with the
    direction each joint arrives from, pre-compensated.
    """
    margin = plan.poses.joint_margin_deg
    limits = hw.arm.joint_limits_deg
    solved = {
        name: inverse_kinematics(
            targets.position_mm,
            targets.pitch_deg,
            targets.roll_deg,
            model.params,
            limits_deg=limits,
            margin_deg=margin,
        )
        for name, model in models.items()
    }
    loads = plan_loads(plan)
    effects = {
        name: JointEffectModel.stored(model.effects, loads)
        for name, model in models.items()
        if not model.geometric
    }

    def slack(name: str, q: FloatArray) -> FloatArray | float:
        effect = effects.get(name)
        return 0.0 if effect is None else effect.largest_correction_deg(q, models[name].params)

    # Reachable with every model, and commandable once compensated (either way a joint may
    # arrive) and led in: a target the driver would refuse half-way is never started.
    reachable = np.logical_and.reduce(
        [r.ok & commandable(plan, limits, r.q, slack(name, r.q)) for name, r in solved.items()]
    )
    if not reachable.any():
        raise FaultError("verification: no target is reachable with every model")
    first = next(iter(solved.values())).q[reachable]
    order = sequence_poses(first, plan.motion.profile(), min_change_deg=0.0).order
    indices = np.flatnonzero(reachable)[order]
    errors: dict[str, FloatArray] = {}
    for name, result in solved.items():
        err: list[float] = []
        model = models[name]
        effect = effects.get(name)
        here = hw.arm.read_positions().q_deg
        for i in indices:
            if stop is not None and stop.is_set():
                raise StopRequested
            q = result.q[i]
            if effect is not None:
                q = effect.motor_angles(q, model.params, arrival_directions(plan, here, q))[0]
            here = q
            move_to_pose(hw, q, plan)
            state = settle(hw.arm, plan, stop)
            sample = measure_pose(hw, plan.sampling, stop)
            if stop is not None and stop.is_set():
                raise StopRequested
            e = float(np.linalg.norm(sample.position - targets.position_mm[i]))
            err.append(e)
            if rec is not None:
                rec.write(
                    "/campaign/verification",
                    verification_pose(name, i, targets.position_mm[i], state, sample.position, e),
                )
        errors[name] = np.array(err)
        if rec is not None:
            rec.flush()
    return Verification(errors)
