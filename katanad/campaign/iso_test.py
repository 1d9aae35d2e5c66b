"""The ISO 9283 pose accuracy and repeatability test on the arm: the standard's five poses,
commanded through katanad's IK with a model, each attained pose measured and recorded.

What is implemented (ISO 9283 §7.2, stated here because the standard leaves the choice to the
tester in places):

- **Poses**: the plan's test cube (the largest ISO 9283 cube of its workspace, as the campaign's
  poses use, shrunk about its centre until one wrist orientation reaches all five poses), the
  test plane one of its diagonal planes (``verification.iso9283_plane``), P1 the cube's centre
  and P2..P5 on the plane's diagonals at 10 % of the diagonal from its corners
  (``katanad.poses.iso_test_poses``). The cube used is in ``iso9283.json``.
- **Orientation**: the commanded a, b, c are the model's tool frame, the attained ones the
  tracker's tool body. They compare only where the body's frame is the tool frame (the emulator;
  a real tool body must be registered to it, else AP_a/b/c report the mounting rotation; AP and
  RP of the position do not depend on it).
- **Order and approach**: every cycle visits P1, P2, P3, P4, P5 in that order, and before the
  first cycle the arm moves to P5 (unrecorded), so every pose is always approached from the same
  pose, along the same path: the unidirectional approach the standard's pose tests prescribe. A
  test resumed after a fault first moves to the pose before the next one, for the same reason.
  That first move comes to its pose from ``motion.final_approach_deg`` away, each joint from the
  side it arrives from within the cycle, so a joint the test hardly moves (the wrist roll: one
  orientation for all five poses) has its gear play on a known side, not on whichever side the
  arm's earlier work left it (``cycle_arrivals``).
- **Each attained pose** is settled and sampled exactly as a campaign's (``motion.settle_*``,
  ``sampling.*``), then recorded on ``/iso9283/attained``.
- **Statistics** (``katanad.metrology.iso9283``): AP and RP per pose from the recorded poses.
"""

from __future__ import annotations

import json
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from katanad import payloads
from katanad.calibration.problem import JointEffectModel
from katanad.campaign.approach import Approach
from katanad.campaign.hardware import (
    Hardware,
    commandable,
    move_to_pose,
    settle,
)
from katanad.campaign.measurements import plan_loads
from katanad.campaign.stop import StopRequested
from katanad.campaign.verify import measure_pose
from katanad.errors import FaultError, InputError
from katanad.kinematics.forward import forward_kinematics
from katanad.kinematics.inverse import inverse_kinematics
from katanad.kinematics.model import NOMINAL, ArmModel, FloatArray
from katanad.metrology.iso9283 import PoseCharacteristics, abc_deg, iso_characteristics
from katanad.plan import Plan
from katanad.plots import plot_iso9283
from katanad.poses.iso9283 import Cube, largest_cube
from katanad.poses.iso_test_poses import (
    IsoPoses,
    NoCommonOrientationError,
    common_orientation,
    common_orientation_cube,
    iso_poses,
)
from katanad.recording.writer import CampaignRecorder

TOPIC = "/iso9283/attained"
#: The model `katanad iso9283` commands with: the one the arm holds.
STORED = "stored"


def iso9283_file(model: str) -> str:
    """The test's result file: ``iso9283.json`` for the stored model, else per model."""
    return "iso9283.json" if model == STORED else f"iso9283-{model}.json"


def iso9283_plot(model: str) -> str:
    return "iso9283.svg" if model == STORED else f"iso9283-{model}.svg"


@dataclass(frozen=True)
class IsoTest:
    """One test to run: the five poses commanded with the model ``params``, named ``model``
    in the recording (``stored``, or a campaign's ``old`` and ``new``)."""

    model: str
    poses: IsoPoses
    cube: Cube
    pitch_deg: float
    roll_deg: float
    q_deg: FloatArray  # (5, 5): per pose, the motor angles commanded (IK, then effects)
    #: (5, 5): per pose, where the test's first move to it (at the start, or on resume) comes
    #: from: each joint on the side it arrives from within the cycle
    approach_deg: FloatArray
    commanded_abc_deg: FloatArray  # (5, 3): the tool orientation the model says they give
    cycles: int
    #: the model's joint effects, compliance and play, pre-compensated in ``q_deg``
    compensated: bool = False

    @property
    def steps(self) -> list[tuple[int, int]]:
        """(cycle, pose index) in the order they are measured."""
        return [(c, k) for c in range(1, self.cycles + 1) for k in range(len(self.poses.names))]

    def document(self, results: dict[str, PoseCharacteristics]) -> dict[str, Any]:
        """``iso9283.json``: the test and each pose's characteristics."""
        return {
            "model": self.model,
            "cycles": self.cycles,
            "plane": self.poses.plane,
            "cube": {"corner_mm": self.cube.corner.tolist(), "side_mm": self.cube.side},
            "orientation": {"pitch_deg": self.pitch_deg, "roll_deg": self.roll_deg},
            "joint_effects_compensated": self.compensated,
            "poses": {name: result.to_json() for name, result in results.items()},
        }


def plan_iso_test(plan: Plan, limits_deg: FloatArray, arm_model: ArmModel, model: str) -> IsoTest:
    """The test of ``plan`` (its cube, ``verification.iso9283_*``) commanded with ``arm_model``
    (named ``model``) and its joint effects, if it has them: every pose is always approached
    from the one before it, so each pose's motor angles, compliance under the plan's loads and
    play pre-compensated, are fixed.

    The poses and the wrist orientation are the test's, not a model's: found with the nominal
    model, so the tests of an old and a new model command the same points the same way. The
    cube is the plan's largest ISO 9283 cube, shrunk about its centre until one orientation
    reaches all five poses (the 200 mm tool offset makes the corners of the largest cube need
    opposite wrist pitches)."""
    limits = plan.poses.workspace(limits_deg)
    plane = plan.verification.iso9283_plane
    try:
        cube = common_orientation_cube(largest_cube(limits), NOMINAL, limits, plane)
        poses = iso_poses(cube, plane)
        pitch, roll = common_orientation(poses.positions_mm, NOMINAL, limits)
    except NoCommonOrientationError as exc:
        raise InputError(f"ISO 9283 on plane {plane}: {exc}") from None
    params = arm_model.params
    solved = inverse_kinematics(
        poses.positions_mm,
        pitch,
        roll,
        params,
        limits_deg=limits_deg,
        margin_deg=limits.joint_margin_deg,
    )
    if not solved.ok.all():
        missing = ", ".join(n for n, ok in zip(poses.names, solved.ok, strict=True) if not ok)
        raise FaultError(f"ISO 9283: the {model} model cannot reach {missing} inside the limits")
    commanded = abc_deg(forward_kinematics(solved.q, params).rotation)
    q = solved.q
    arrivals = cycle_arrivals(plan, q)
    compensated = not arm_model.geometric
    if compensated:
        effects = JointEffectModel.stored(arm_model.effects, plan_loads(plan))
        q = effects.motor_angles(q, params, arrivals)
    approach = q - plan.motion.final_approach_deg * arrivals
    outside = ~(commandable(plan, limits_deg, q) & commandable(plan, limits_deg, approach))
    if outside.any():  # compensated or led in beyond a limit: the driver would refuse it
        missing = ", ".join(n for n, out in zip(poses.names, outside, strict=True) if out)
        raise FaultError(
            f"ISO 9283: the {model} model's motor angles for {missing} leave the joint limits "
            "once compensated and led in; raise poses.joint_margin_deg"
        )
    cycles = plan.verification.iso9283_cycles
    return IsoTest(model, poses, cube, pitch, roll, q, approach, commanded, cycles, compensated)


def cycle_arrivals(plan: Plan, q_deg: FloatArray) -> FloatArray:
    """The direction (+1, -1) each joint arrives at each pose (rows of ``q_deg``) from in a
    cycle repeated over and over, each pose from the one before it (the last before the first).

    Kept as the campaign keeps it (``Approach``): a move too short to carry a joint across its
    play (none, for a joint the cycle holds still) keeps the direction of the one before. A
    joint that never travels further within the cycle arrives from below, as the test's first
    move brings it (``IsoTest.approach_deg``); with a unidirectional final approach every joint
    arrives from below everywhere."""
    q = np.asarray(q_deg, dtype=float)
    if plan.motion.final_approach == "unidirectional":
        return np.ones_like(q)
    approach = Approach(direction=np.ones(q.shape[1]))
    approach.start(q[-1])  # P5 before P1
    arrivals = np.empty_like(q)
    # Twice round (five poses each): the second round starts with the first's last travels,
    # as every cycle but the first does.
    for _ in range(2):
        for k, pose in enumerate(q):
            approach.move(pose)
            arrivals[k] = approach.direction
    return arrivals


def attained_records(records: Sequence[dict[str, Any]], model: str) -> list[dict[str, Any]]:
    """The recorded attained poses of one model's test, in measuring order."""
    return [r for r in records if r.get("model") == model]


def run_iso_test(
    hw: Hardware,
    test: IsoTest,
    plan: Plan,
    rec: CampaignRecorder,
    done: int,
    progress: Callable[[int, str], None],
    stop: threading.Event | None = None,
) -> None:
    """Measure the test's steps from ``done`` on (the ones recorded earlier are kept), calling
    ``progress(steps done, what)`` after each; a stop request raises StopRequested."""
    steps = test.steps
    if done >= len(steps):
        return

    def move(k: int) -> None:
        move_to_pose(hw, test.q_deg[k], plan)

    # The approach: from the pose before the next one (P5 before the first cycle's P1), reached
    # with every joint's play on the side the cycle will keep it on.
    before = steps[done - 1][1] if done else len(test.poses.names) - 1
    move_to_pose(hw, test.approach_deg[before], plan)
    move(before)
    for t in range(done, len(steps)):
        if stop is not None and stop.is_set():
            raise StopRequested
        cycle, k = steps[t]
        move(k)
        state = settle(hw.arm, plan, stop)
        sample = measure_pose(hw, plan.sampling, stop)
        if stop is not None and stop.is_set():
            raise StopRequested  # the pose is measured again on resume
        name = test.poses.names[k]
        rec.write(
            TOPIC,
            payloads.iso9283_attained(
                test.model,
                name,
                cycle,
                (test.poses.positions_mm[k], test.commanded_abc_deg[k]),
                (sample.position, abc_deg(sample.rotation)),
                state,
            ),
        )
        rec.flush()
        progress(t + 1, f"cycle {cycle}/{test.cycles}, {name}")


def iso_results(test: IsoTest, records: Sequence[dict[str, Any]]) -> dict[str, PoseCharacteristics]:
    """The characteristics of each pose from the test's recorded attained poses (every cycle
    complete: a test is evaluated only once measured to the end)."""
    mine = attained_records(records, test.model)
    names = list(test.poses.names)
    if len(mine) != len(test.steps):
        raise FaultError(
            f"ISO 9283 ({test.model}): {len(mine)} of {len(test.steps)} poses recorded"
        )
    order = sorted(mine, key=lambda r: (int(r["cycle"]), names.index(r["pose"])))
    shape = (test.cycles, len(names), 3)
    attained = np.array([r["attained_mm"] for r in order], dtype=float).reshape(shape)
    attained_abc = np.array([r["attained_abc_deg"] for r in order], dtype=float).reshape(shape)
    return iso_characteristics(
        test.poses.names,
        test.poses.positions_mm,
        test.commanded_abc_deg,
        attained,
        attained_abc,
    )


def attained_by_pose(test: IsoTest, records: Sequence[dict[str, Any]]) -> dict[str, FloatArray]:
    """Per pose, the attained positions (n, 3) of the test's records (for the plot)."""
    mine = attained_records(records, test.model)
    return {
        name: np.array([r["attained_mm"] for r in mine if r["pose"] == name], dtype=float)
        for name in test.poses.names
    }


def write_iso_outputs(
    directory: Path, test: IsoTest, records: Sequence[dict[str, Any]]
) -> dict[str, Any]:
    """The test's result file and plot from its records; returns the result document."""
    results = iso_results(test, records)
    doc = test.document(results)
    (directory / iso9283_file(test.model)).write_text(
        json.dumps(doc, indent=1) + "\n", encoding="utf-8"
    )
    plot_iso9283(
        directory / iso9283_plot(test.model),
        results,
        attained_by_pose(test, records),
        f"ISO 9283, {test.model} model: {test.cycles} cycles, plane {test.poses.plane}",
    )
    return doc
