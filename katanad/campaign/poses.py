"""A plan's measurement poses: generated or loaded, chosen, ordered, and summarised.

Joins ``katanad.poses`` (where poses can be) with the plan (how many, how fast the arm moves)
without touching hardware, so ``katanad poses plan.yaml`` shows exactly what a campaign would
measure.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from katanad.calibration.identifiability import Identifiability, analyse
from katanad.calibration.problem import EXTENDED_NAMES, extend, linearise_extended
from katanad.errors import InputError
from katanad.interchange.csv import read_pose_list
from katanad.kinematics.forward import forward_kinematics
from katanad.kinematics.model import NOMINAL, PAPER_PARAMETERS, PARAMETER_NAMES, FloatArray
from katanad.plan import MAX_POSES, Plan
from katanad.poses.iso9283 import Cube, cube_poses, first_outside, largest_cube
from katanad.poses.optimal import detmax
from katanad.poses.sequence import PoseOrder, SequencingError, sequence_poses
from katanad.recording.pose_record import PoseRecord


@dataclass(frozen=True)
class PosePlan:
    q_deg: FloatArray  # (N, 5) in measuring order
    cube: Cube | None
    sequence: PoseOrder
    identifiability: Identifiability


def candidate_names(plan: Plan) -> list[str]:
    chosen = plan.calibration.parameters
    if chosen == "paper":
        return list(PAPER_PARAMETERS)
    if chosen == "all":
        return list(PARAMETER_NAMES)
    return list(chosen)


def _stacked_jacobian(q: FloatArray, names: list[str]) -> FloatArray:
    columns = [EXTENDED_NAMES.index(n) for n in names]
    jac: FloatArray = linearise_extended(q, extend(NOMINAL))[1][:, :, columns]
    return jac


#: Told what pose planning is doing, now: one short line (a stage, and how far it is).
PlanningProgress = Callable[[str], None]


def _silent(_: str) -> None:
    pass


def listed_poses(plan: Plan, limits_deg: FloatArray) -> FloatArray:
    """The poses of ``poses.file`` (generator list) on an arm with joint limits ``limits_deg``,
    each checked as generated poses are: inside the limits less ``poses.joint_margin_deg``, the
    arm above the table plus ``poses.floor_clearance_mm``, at most MAX_POSES of them; InputError
    naming the file and row otherwise. Cheap (no ordering): admission runs it too."""
    path = Path(str(plan.poses.file))
    poses = read_pose_list(path, limits_deg, MAX_POSES)
    outside = first_outside(poses.q_deg, plan.poses.workspace(limits_deg))
    if outside is not None:
        i, why = outside
        raise InputError(f"{path}: row {poses.rows[i]}: {why}")
    return poses.q_deg


def plan_poses(
    plan: Plan, limits_deg: FloatArray, progress: PlanningProgress = _silent
) -> PosePlan:
    """Generate (or load), choose and order the plan's poses on an arm with joint limits
    ``limits_deg`` (5, 2), telling ``progress`` each stage (a 1000-pose plan, or DETMAX over
    5000 candidates, takes minutes)."""
    p = plan.poses
    limits = p.workspace(limits_deg)
    cube: Cube | None = None
    if p.generator == "list":
        q = listed_poses(plan, limits_deg)
    else:
        progress("finding the largest ISO 9283 cube")
        cube = largest_cube(limits)
        if p.generator == "iso9283-cube":
            progress(f"generating {p.count} poses in the cube")
            q = cube_poses(limits, p.count, p.seed, cube).q_deg
        else:
            progress(f"generating {p.candidates} candidate poses in the cube")
            candidates = cube_poses(limits, p.candidates, p.seed, cube).q_deg
            names = candidate_names(plan)
            kept = analyse(
                _stacked_jacobian(candidates, names).reshape(-1, len(names)), names, len(candidates)
            )
            jac = _stacked_jacobian(candidates, kept.identified)

            def exchanged(done: int, most: int) -> None:
                progress(
                    f"choosing {p.count} of {len(candidates)} candidates (DETMAX): "
                    f"{done} exchanges (at most {most})"
                )

            progress(f"choosing {p.count} of {len(candidates)} candidates (DETMAX)")
            rng = np.random.default_rng(p.seed)
            q = candidates[detmax(jac, p.count, rng, progress=exchanged)]

    def refined(done: int, total: int) -> None:
        progress(f"ordering {len(q)} poses: {done} of {total} paths refined")

    progress(f"ordering {len(q)} poses")
    try:
        m = plan.motion
        lead_in = m.final_approach_deg if m.final_approach == "unidirectional" else 0.0
        sequence = sequence_poses(
            q, m.profile(), p.min_joint_change_deg, progress=refined, lead_in_deg=lead_in
        )
    except SequencingError as exc:
        raise InputError(f"poses: {exc}") from None
    ordered = q[sequence.order]
    names = candidate_names(plan)
    identifiability = analyse(
        _stacked_jacobian(ordered, names).reshape(-1, len(names)), names, len(ordered)
    )
    return PosePlan(ordered, cube, sequence, identifiability)


def describe(poses: PosePlan) -> str:
    """What ``katanad poses`` prints."""
    obs = poses.identifiability.observability()
    lines = [f"poses: {len(poses.q_deg)}"]
    if poses.cube is not None:
        c = poses.cube
        lines.append(
            f"cube: side {c.side:.0f} mm, corner {np.round(c.corner, 1).tolist()} mm (nominal base frame)"
        )
    s = poses.sequence
    lines.append(
        f"estimated motion time: {s.total_s:.0f} s ordered vs {s.unordered_s:.0f} s as generated "
        f"({s.unordered_violations} steps there left a joint still)"
        + (
            f"; the unidirectional final approach's lead-ins add {s.lead_in_s:.0f} s "
            f"({s.lead_in_s / (s.total_s - s.lead_in_s):.0%})"
            if s.lead_in_s > 0
            else ""
        )
    )
    steps = np.abs(np.diff(poses.q_deg, axis=0))
    if len(steps):
        lines.append(f"smallest joint change between consecutive poses: {steps.min():.2f} deg")
    lines.append(
        f"observability: rank {obs['rank']}, condition {obs['condition']:.1f}, O1 {obs['O1']:.4g}, "
        f"held: {', '.join(poses.identifiability.fixed) or 'none'}"
    )
    tool = forward_kinematics(poses.q_deg).position
    lines.append(f"tool z range: {tool[:, 2].min():.0f} .. {tool[:, 2].max():.0f} mm")
    return "\n".join(lines)


def holdout_split(plan: Plan, n: int) -> list[str]:
    """Each of ``n`` poses' split: a seeded ``calibration.holdout`` fraction held out
    (``valid``), the rest calibrates (``calib``)."""
    held = np.zeros(n, dtype=bool)
    count = round(plan.calibration.holdout * n)
    held[np.random.default_rng(plan.poses.seed + 7).permutation(n)[:count]] = True
    return ["valid" if h else "calib" for h in held]


#: How far a recorded pose may stand from its planned angles: the servo settles within counts
#: (hundredths of a degree), and consecutive poses differ by degrees on every joint.
RESUMED_POSE_TOLERANCE_DEG = 0.5


def check_resumed_poses(
    directory: Path, records: Sequence[PoseRecord], planned: FloatArray
) -> None:
    """Refuse to resume a campaign whose recorded poses are not the ones its plan now gives (a
    katanad whose pose planning or ordering changed would measure some poses twice and others
    never); the message names the first pose that differs."""
    if not records:
        return
    index = np.array([r.pose_index for r in records])
    inside = index < len(planned)
    measured = np.array([r.q_deg for r in records])
    apart = np.full(len(records), np.inf)
    apart[inside] = np.abs(measured[inside] - planned[index[inside]]).max(axis=1)
    wrong = np.flatnonzero(apart > RESUMED_POSE_TOLERANCE_DEG)
    if wrong.size:
        k = int(wrong[0])
        there = (
            f"plans {np.round(planned[index[k]], 2).tolist()} deg there"
            if inside[k]
            else f"plans only {len(planned)} poses"
        )
        raise InputError(
            f"{directory}: pose {index[k]} was measured at {np.round(measured[k], 2).tolist()} "
            f"deg, but this katanad {there}: the plan's poses are not the ones this campaign "
            "began with (a katanad whose pose planning changed); finish it with the katanad "
            "that started it, or start a new campaign"
        )
