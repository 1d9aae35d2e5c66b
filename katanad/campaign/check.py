"""``katanad check``: a few minutes that prove the arm, the tracker and the model agree before a
campaign spends hours on them. It writes nothing to the arm.

At the start pose (``check.start_deg``, else the planned pose nearest the middle of the plan's
pose set, with room for the steps) the tracker is watched standing still (its noise and how many
frames see the target); then each joint alone goes -step, +step and back, every stop measured as
a campaign measures a pose, in the tracker's own frame. ``katanad.calibration.check`` judges the
points. ``check.json`` keeps every figure, ``check.md`` the verdict a person reads in seconds.
"""

from __future__ import annotations

import json
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from katanad import payloads
from katanad.arm import JointState
from katanad.calibration.check import (
    CheckAnalysis,
    CheckLimits,
    JointFinding,
    analyse,
    tracker_problems,
)
from katanad.campaign.hardware import Hardware, move_to_pose, settle
from katanad.campaign.identity import Identity, identify, identity_json, identity_lines
from katanad.campaign.poses import plan_poses
from katanad.campaign.stop import StopRequested
from katanad.campaign.verify import measure_pose
from katanad.drivers.tracker.sampling import collect_frames
from katanad.errors import FaultError, InputError
from katanad.kinematics.model import N_JOINTS, FloatArray, within_limits
from katanad.plan import Plan
from katanad.poses.iso9283 import first_outside
from katanad.telemetry import CampaignTelemetry

#: Told what the check is doing: its step, the number of steps, and a word for it.
CheckProgress = Callable[[int, int, str], None]


def _quiet(done: int, total: int, what: str) -> None:
    pass


@dataclass(frozen=True)
class CheckStops:
    """The stops of the check (N, 5, model degrees) and which joint each moved from the start:
    -j for the -step of joint j, +j for its +step, 0 at the start and each return to it."""

    q_deg: FloatArray
    moved: FloatArray


def check_stops(start_deg: FloatArray, step_deg: float) -> CheckStops:
    """The start, then per joint its -step, its +step and the start again (1 + 3 x 5 stops)."""
    start = np.asarray(start_deg, dtype=float)
    rows, moved = [start], [0]
    for j in range(N_JOINTS):
        for sign in (-1.0, 1.0):
            stop = start.copy()
            stop[j] += sign * step_deg
            rows.append(stop)
            moved.append(int(sign) * (j + 1))
        rows.append(start)
        moved.append(0)
    return CheckStops(np.array(rows), np.array(moved))


def start_pose(plan: Plan, limits_deg: FloatArray, planned: FloatArray | None = None) -> FloatArray:
    """Where the check starts: ``check.start_deg``, or the planned pose (``planned``, the plan's
    pose set if None) nearest the per-joint median of the pose set whose every stop stays inside
    the limits less the margin and above the table. InputError naming the key if none does."""
    workspace = plan.poses.workspace(limits_deg)
    step = plan.check.step_deg

    def fits(start: FloatArray) -> bool:
        stops = check_stops(start, step).q_deg
        return bool(
            within_limits(stops, limits_deg, workspace.joint_margin_deg).all()
            and first_outside(stops, workspace) is None
        )

    if plan.check.start_deg is not None:
        start = np.array(plan.check.start_deg)
        if not fits(start):
            raise InputError(
                f"check.start_deg: {list(plan.check.start_deg)} leaves no room for check.step_deg "
                f"{step:g} inside the joint limits less poses.joint_margin_deg and above the table"
            )
        return start
    if planned is None:
        planned = plan_poses(plan, limits_deg).q_deg
    order = np.argsort(np.linalg.norm(planned - np.median(planned, axis=0), axis=1))
    for i in order:
        if fits(planned[i]):
            return np.array(planned[i])
    raise InputError(
        f"check: no planned pose leaves room for check.step_deg {step:g} inside the joint limits; "
        "set check.start_deg or a smaller step"
    )


@dataclass(frozen=True)
class CheckRun:
    """What the check measured and found."""

    stops: CheckStops
    read_deg: FloatArray  # (N, 5): the encoders' model angles at each stop
    tracker_mm: FloatArray  # (N, 3): the tool at each stop, in the tracker's frame
    visible: float  # of the frames at standstill, the fraction that saw the target
    noise_mm: FloatArray  # (3,) per axis at standstill
    #: None where the tracker failed at standstill and the joints were not moved.
    analysis: CheckAnalysis | None
    tracker_problems: tuple[str, ...] = ()
    duration_s: float = 0.0  # from the first move to the last measurement
    identity: Identity | None = None

    @property
    def passed(self) -> bool:
        return not self.problems

    @property
    def problems(self) -> list[str]:
        """Every problem found, each joint's named; none where nothing was found wrong."""
        known = [*(self.identity.problems if self.identity else ()), *self.tracker_problems]
        if self.analysis is None:
            return known or ["the joints were not measured"]
        joints = [f"joint {j.joint} {p}" for j in self.analysis.joints for p in j.problems]
        return [*known, *joints, *self.analysis.problems]


def check_first(
    hw: Hardware,
    plan: Plan,
    directory: Path,
    stop: threading.Event,
    event: Callable[[str, str], None],
    progress: Callable[[int, int], None],
    planned: FloatArray,
    on_move: Callable[[FloatArray], None],
    skip: bool = False,
) -> None:
    """A campaign's check before it measures any pose, unless the plan (``check.enabled``) or
    ``run-campaign --skip-check`` (``skip``) leaves it out, which ``event`` records. Its verdict
    goes to ``check.md`` in ``directory``; a failed check ends the campaign (FaultError) with
    nothing measured and nothing written."""
    if not plan.check.enabled or skip:
        why = "check.enabled: false" if not plan.check.enabled else "--skip-check"
        event("check-skipped", f"the arm check was left out ({why})")
        return
    result = run_check(hw, plan, stop, lambda k, n, _: progress(k, n), planned, on_move)
    write_check(directory, result, plan)
    if not result.passed:
        message = f"the arm check failed: {'; '.join(result.problems)}"
        event("check-failed", message)
        raise FaultError(
            f"{message}; no pose was measured and nothing written ({directory / 'check.md'})"
        )
    event("checked", f"the arm check passed ({result.duration_s:.0f} s)")


def limits_of(plan: Plan) -> CheckLimits:
    c = plan.check
    return CheckLimits(
        ratio_tolerance=c.ratio_tolerance,
        tool_tolerance_mm=c.tool_tolerance_mm,
        registration_limit_mm=c.registration_limit_mm,
        noise_limit_mm=c.noise_limit_mm,
    )


def run_check(
    hw: Hardware,
    plan: Plan,
    stop: threading.Event | None = None,
    progress: CheckProgress = _quiet,
    planned: FloatArray | None = None,
    on_move: Callable[[FloatArray], None] | None = None,
    on_state: Callable[[JointState], None] | None = None,
) -> CheckRun:
    """Measure the check's stops on the connected arm (homed) and judge them; ``planned``: the
    plan's poses, if already planned; ``on_move`` is told each target before the arm moves
    (a campaign follows which way each joint last travelled), ``on_state`` each stop's joint
    state once the arm has settled there."""
    limits = hw.arm.joint_limits_deg
    stops = check_stops(start_pose(plan, limits, planned), plan.check.step_deg)
    began = time.monotonic()
    total = len(stops.q_deg) + 1
    cancelled = None if stop is None else stop.is_set
    move_to_pose(hw, stops.q_deg[0], plan, on_move)
    settle(hw.arm, plan, stop)
    progress(0, total, "watching the tracker at standstill")
    frames = collect_frames(hw.tracker, plan.check.noise_frames, 30.0, cancelled)
    if stop is not None and stop.is_set():
        raise StopRequested
    seen = np.array([f.position for f in frames if f.valid]).reshape(-1, 3)
    noise = seen.std(axis=0, ddof=1) if len(seen) > 1 else np.full(3, np.nan)
    visible = len(seen) / max(len(frames), 1)
    reasons = Counter(f.reason for f in frames if not f.valid).most_common(1)
    rejected = reasons[0][0] if reasons else ""
    bad_tracker = tracker_problems(noise, visible, limits_of(plan), rejected)
    identity = identify(hw.arm.identity, limits, hw.arm.model, plan, frames, hw.tracker)
    if bad_tracker:
        empty = np.zeros((0, N_JOINTS))
        elapsed = time.monotonic() - began
        return CheckRun(
            stops, empty, np.zeros((0, 3)), visible, noise, None, tuple(bad_tracker), elapsed,
            identity,
        )  # fmt: skip
    read, tracker = [], []
    for k, q in enumerate(stops.q_deg, start=1):
        joint = int(abs(stops.moved[k - 1]))
        progress(k, total, f"joint {joint}" if joint else "start pose")
        move_to_pose(hw, q, plan, on_move)
        state = settle(hw.arm, plan, stop)
        if on_state is not None:
            on_state(state)
        # Measured as a campaign measures a pose (its retries and spread limit), in the plan's
        # base frame; the check takes the points back into the tracker's own frame.
        sample = measure_pose(hw, plan.sampling, stop, f"check: stop {k}")
        if stop is not None and stop.is_set():
            raise StopRequested
        read.append(state.q_deg)
        tracker.append(hw.base.rotation @ sample.position + hw.base.translation)
    read_deg, tracker_mm = np.array(read), np.array(tracker)
    analysis = analyse(
        read_deg, tracker_mm, stops.moved, plan.check.step_deg, noise, limits_of(plan)
    )
    elapsed = time.monotonic() - began
    return CheckRun(stops, read_deg, tracker_mm, visible, noise, analysis, (), elapsed, identity)


def telemetry_state(telemetry: CampaignTelemetry) -> Callable[[JointState], None]:
    """``on_state`` publishing each stop's joints (``state/joints``: Zenoh, the live view)."""
    return lambda state: telemetry.publish("state/joints", payloads.joint_state(state))


def _joint_json(j: JointFinding) -> dict[str, Any]:
    return {
        "angle_deg": j.angle_deg,
        "scale": j.scale,
        "zero_deg": j.zero_deg,
        "problems": list(j.problems),
    }


def check_document(run: CheckRun, plan: Plan) -> dict[str, Any]:
    """``check.json``: every figure of the check."""
    a = run.analysis

    def registration(r: Any) -> dict[str, Any]:
        return {
            "rotation": r.rotation.tolist(),
            "translation_mm": r.translation.tolist(),
            "residual_rms_mm": r.residual_rms_mm,
            "residual_max_mm": r.residual_max_mm,
        }

    doc: dict[str, Any] = {
        "passed": run.passed,
        "problems": run.problems,
        "step_deg": plan.check.step_deg,
        "duration_s": run.duration_s,
        "limits": limits_of(plan).__dict__,
        "tracker": {"noise_mm": run.noise_mm.tolist(), "visible": run.visible},
        "identity": None if run.identity is None else identity_json(run.identity),
    }
    if a is None:
        return doc
    return doc | {
        "registration": {"nominal": registration(a.nominal), "fitted": registration(a.fitted)},
        "tool_length_mm": a.tool_length_mm,
        "joints": {str(j.joint): _joint_json(j) for j in a.joints},
        "stops": [
            {
                "moved": int(m),
                "commanded_deg": c.tolist(),
                "read_deg": r.tolist(),
                "tracker_mm": t.tolist(),
            }
            for m, c, r, t in zip(
                run.stops.moved, run.stops.q_deg, run.read_deg, run.tracker_mm, strict=True
            )
        ],
    }


def check_text(run: CheckRun) -> str:
    """``check.md``: the verdict, a table a person reads in ten seconds, each failure's cause."""
    a = run.analysis
    lines = [f"# Arm check: {'PASSED' if run.passed else 'FAILED'} ({run.duration_s:.0f} s)", ""]
    if run.identity is not None:
        lines += identity_lines(run.identity)
    noise = (
        f"noise {', '.join(f'{v:.4f}' for v in run.noise_mm)} mm (x, y, z)"
        if np.all(np.isfinite(run.noise_mm))
        else "noise not measurable"
    )
    tracker = (
        f"- tracker at standstill: {noise}, the target seen in {run.visible:.0%} of the frames"
    )
    if a is None:
        lines += [tracker, "", "The joints were not moved: the tracker cannot measure them.", ""]
        lines += ["## Problems", "", *(f"- {p}" for p in run.problems)]
        return "\n".join(lines) + "\n"
    lines += [
        "| joint | motion vs model | turns per commanded deg | fitted zero | verdict |",
        "|---|---:|---:|---:|---|",
    ]
    for j in a.joints:
        zero = "held by the placement" if j.zero_deg is None else f"{j.zero_deg:+.3f} deg"
        verdict = "; ".join(j.problems) or "ok"
        lines.append(f"| {j.joint} | {j.angle_deg:.1f} deg | {j.scale:.4f} | {zero} | {verdict} |")
    tool = "not fitted" if a.tool_length_mm is None else f"{a.tool_length_mm:.2f} mm"
    lines += [
        "",
        tracker,
        f"- registration: {a.fitted.residual_rms_mm:.3f} mm RMS, {a.fitted.residual_max_mm:.3f} "
        f"mm max with the fitted zeros ({a.nominal.residual_rms_mm:.3f} mm with the nominal "
        f"model, which places the base's origin at {np.round(a.nominal.translation, 2).tolist()} "
        "mm in the tracker's frame)",
        f"- tool point: {tool} from the wrist",
    ]
    others = [*(run.identity.problems if run.identity else ()), *a.problems]
    if others:
        lines += ["", "## Problems", "", *(f"- {p}" for p in others)]
    return "\n".join(lines) + "\n"


def write_check(directory: Path, run: CheckRun, plan: Plan) -> None:
    """``check.json`` and ``check.md`` in ``directory``."""
    (directory / "check.json").write_text(
        json.dumps(check_document(run, plan), indent=1) + "\n", encoding="utf-8"
    )
    (directory / "check.md").write_text(check_text(run), encoding="utf-8")
