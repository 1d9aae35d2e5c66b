"""One calibration campaign: connect, measure every pose, calibrate, write back, verify, report.

Everything that happens is recorded in the campaign directory as it happens: the plan
(``plan.yaml``), the recording (``campaign-NNN.mcap``, one segment per run, so a resumed campaign
never touches a file a crash may have cut), the parameters the arm held before
(``params-before.yaml``), and once calibrated ``report.md``, ``result.json`` and the plots,
whatever ends the campaign after that (a stop, a fault, a failed verification: the report then
says how it ended, and holds what was done by then).

Faults: a pose whose measurement keeps failing is skipped and reported, and the campaign goes
on; a motor fault or a lost node (the driver has already quick-stopped the arm), a tracker that
does not come back, or a stop request end the campaign with status ``interrupted``: the arm
holds, the recording is finished, and ``--resume DIR`` continues from the last completed pose.

A stop request (``request_stop()``: SIGTERM, Ctrl-C, an abort) is acted on within one driver poll
period in a move or homing (the arm quick-stops), between tracker frames while sampling, at once
while settling, and between the phases; a write-back in progress is finished first, never left
half-way. Resuming re-runs the phases not yet finished: a campaign that wrote back does not write
again, one that finished is not resumed at all, unless its write-back failed (``ended.py``). A
written model verification finds no better than the old one is put back (``write_back.py``).
"""

from __future__ import annotations

import functools
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import yaml

from katanad import __version__, payloads
from katanad.arm import Arm, JointState
from katanad.arm.backends import check_model_writable, planned_joint_limits
from katanad.campaign.approach import Approach
from katanad.campaign.check import check_first
from katanad.campaign.directory import keep_plan, prepare_directory, segment_path
from katanad.campaign.ended import ended, failure, refuse_other_kind
from katanad.campaign.hardware import Hardware, connect, move_to_pose, settle
from katanad.campaign.iso_test import (
    STORED,
    attained_records,
    plan_iso_test,
    run_iso_test,
    write_iso_outputs,
)
from katanad.campaign.iso_test import TOPIC as ISO_TOPIC
from katanad.campaign.lock import RobotLock
from katanad.campaign.measurements import calibrate, measurements_from_recording
from katanad.campaign.model_before import model_before
from katanad.campaign.outcome import Outcome, improvement_text
from katanad.campaign.poses import check_resumed_poses, holdout_split, plan_poses
from katanad.campaign.report import write_iso_report, write_report
from katanad.campaign.stop import StopRequested
from katanad.campaign.verify import verification_targets, verify
from katanad.campaign.write_back import put_back, write_back
from katanad.drivers.errors import (
    ArmCollisionError,
    ArmFaultError,
    ArmHaltedError,
)
from katanad.drivers.tracker import (
    InsufficientFramesError,
    PoseSample,
    SamplingCriteria,
    TrackerConnectionError,
    TrackerError,
    collect_frames,
    summarise_frames,
)
from katanad.errors import REPORTED, InputError
from katanad.interchange.yaml_input import read_yaml
from katanad.kinematics.model import ArmModel, FloatArray
from katanad.plan import Plan, validate
from katanad.progress import Throttled
from katanad.recording.pose_record import PoseRecord
from katanad.recording.reader import Recording, read_recording
from katanad.recording.scene import CampaignScene
from katanad.recording.writer import CampaignRecorder
from katanad.telemetry import CampaignTelemetry, moving_joints


@dataclass(frozen=True)
class Work:
    """What a run of the campaign does once connected: ``planned`` steps (poses), ``done`` of
    them by earlier runs, and ``run(hw, rec, model the arm held, outcome)``."""

    planned: int
    done: int
    run: Callable[[Hardware, CampaignRecorder, ArmModel, Outcome], None]


class Campaign:
    """Runs the plan in ``directory``; ``stop`` (a threading.Event) ends it between poses."""

    def __init__(
        self,
        plan: Plan,
        directory: Path,
        telemetry: CampaignTelemetry | None = None,
        stop: threading.Event | None = None,
        echo: Callable[[str], None] = print,
        progress: Callable[[dict[str, Any]], None] | None = None,
        iso9283_only: bool = False,
        skip_check: bool = False,
    ) -> None:
        self.plan = plan
        #: ``katanad iso9283``: the ISO 9283 test with the stored model, nothing else.
        self.iso9283_only = iso9283_only
        #: ``run-campaign --skip-check``: measure without the arm check (the report says so).
        self.skip_check = skip_check
        self.directory = directory
        self.telemetry = telemetry or CampaignTelemetry(None, plan.robot)
        self.stop = stop or threading.Event()
        self.echo = echo
        self.on_progress = progress
        self.campaign_id = directory.name
        self._started = time.monotonic()
        self._last_error: str | None = None
        self._resumed_at = 0  # poses already measured by earlier runs of this campaign
        self._arm: Arm | None = None  # while connected: a stop request halts it at once
        self._earlier = Recording([])  # what earlier runs of this campaign recorded
        self._approach = Approach()  # which way each joint last travelled
        #: Once calibrated, while the report is not written: writes it (``_finish``).
        self._unreported: Callable[[], None] | None = None

    def request_stop(self) -> None:
        """Ask the campaign to stop: the arm quick-stops and holds, and the campaign ends
        resumable. Sets flags only, so it is safe from a signal handler and from any thread."""
        self.stop.set()
        arm = self._arm
        if arm is not None:
            arm.request_halt()

    def finished(self) -> bool:
        """Whether an earlier run of this campaign ended it (report written): nothing to resume."""
        return ended(self._read_earlier())

    def failure(self) -> str | None:
        """Why a campaign an earlier run ended (``finished()``) ended ``failed``; None if done."""
        return failure(self._read_earlier())

    # -- entry points ------------------------------------------------------------------------

    @classmethod
    def resume(cls, directory: Path, **kwargs: Any) -> Campaign:
        """The campaign of ``directory`` with the plan it was started with."""
        stored = directory / "plan.yaml"
        if not stored.is_file():
            raise InputError(f"{directory}: not a campaign directory (no plan.yaml)")
        doc = read_yaml(stored)
        if doc is None:  # never the default plan: that would start a campaign nobody planned
            raise InputError(f"{stored}: empty; a campaign directory keeps the plan it ran")
        campaign = cls(validate(doc, str(stored)), directory, **kwargs)
        # Before anything asks whether it is done: done as the other kind is no answer.
        refuse_other_kind(campaign._read_earlier(), directory, campaign.iso9283_only)
        return campaign

    def run(self, hardware: Hardware | None = None) -> Outcome:
        self._earlier = self._read_earlier()
        refuse_other_kind(self._earlier, self.directory, self.iso9283_only)
        if ended(self._earlier):  # never reconnect, move, re-calibrate or rewrite it again
            raise InputError(
                f"{self.directory}: campaign {self.campaign_id} is already done (report.md, "
                "result.json); nothing to resume"
            )
        prepare_directory(self.directory)
        if not self.iso9283_only and self.plan.write_back.mode == "apply":  # now, not at the end
            check_model_writable(self.plan.bus)
        keep_plan(self.directory, self.plan)
        work = self._iso9283_only() if self.iso9283_only else self._calibration()
        watched = functools.partial(replace, on_state=moving_joints(self.telemetry))
        if hardware is not None:  # the caller (the service) owns the bus and its lock
            return self._run_with(watched(hardware), work)
        with RobotLock(self.plan.robot, self.plan.bus), connect(self.plan) as connected:
            return self._run_with(watched(connected), work)

    def _calibration(self) -> Work:
        """The campaign's work: measure every pose, then calibrate, write back, verify."""
        poses = plan_poses(
            self.plan, planned_joint_limits(self.plan.bus), Throttled(self._planning)
        )
        split = holdout_split(self.plan, len(poses.q_deg))
        done = {r.pose_index for r in self._earlier.pose_records()}
        check_resumed_poses(self.directory, self._earlier.pose_records(), poses.q_deg)

        def work(hw: Hardware, rec: CampaignRecorder, before: ArmModel, outcome: Outcome) -> None:
            self._event(rec, "started", f"{len(poses.q_deg)} poses, {len(done)} already measured")
            if len(done) < len(poses.q_deg):  # the arm check first (katanad.campaign.check)
                self._approach.start(hw.arm.read_positions().q_deg)
                check_first(hw, self.plan, self.directory, self.stop,
                            functools.partial(self._event, rec),
                            functools.partial(self._progress, "check"), poses.q_deg,
                            self._approach.move, self.skip_check)  # fmt: skip
            self._acquire(hw, rec, poses.q_deg, split, done, outcome)
            outcome.status = "calibrating"
            self._progress("calibrating", len(poses.q_deg), len(poses.q_deg))
            self._finish(hw, rec, before, outcome)

        return Work(len(poses.q_deg), len(done), work)

    def _iso9283_only(self) -> Work:
        """``katanad iso9283``: the ISO 9283 test with the arm's stored model, then its report."""
        steps = 5 * self.plan.verification.iso9283_cycles
        done = len(attained_records(self._earlier.topic(ISO_TOPIC), STORED))

        def work(hw: Hardware, rec: CampaignRecorder, stored: ArmModel, outcome: Outcome) -> None:
            self._event(rec, "started", f"ISO 9283 test: {steps} poses, {done} already measured")
            self._iso9283(hw, rec, STORED, stored, outcome)
            write_iso_report(self.directory, self.plan, outcome)
            self._event(rec, "finished", f"report: {self.directory / 'report.md'}")

        return Work(steps, done, work)

    # -- the phases --------------------------------------------------------------------------

    def _run_with(self, hw: Hardware, work: Work) -> Outcome:
        outcome = Outcome(self.directory, self.campaign_id, "interrupted", work.planned, work.done)
        metadata = {
            "campaign": {
                "id": self.campaign_id,
                "robot": self.plan.robot,
                "software": f"katanad {__version__}",
            },
            "plan": {"yaml": yaml.safe_dump(self.plan.document(), sort_keys=False)},
        }
        scene = CampaignScene.of(self.plan, self._earlier.pose_records())  # resumed: with them
        path = segment_path(self.directory)
        with CampaignRecorder(path, metadata, self.telemetry.tap, scene) as rec:
            self._arm = hw.arm
            try:
                if self.stop.is_set():  # asked before the arm was ours to halt
                    raise StopRequested
                if hw.arm.halted:  # latched by a stop of an earlier campaign: this start lifts it
                    hw.arm.recover()
                    self._event(rec, "recovered", "the arm's latched halt lifted for this campaign")
                event = functools.partial(self._event, rec)
                before = model_before(
                    hw.arm, self.plan, self.directory, self.campaign_id, rec, event
                )
                if hw.arm.needs_homing():
                    self._event(
                        rec, "homing", "encoders not referenced: mechanical-stop calibration"
                    )
                    hw.arm.home()
                work.run(hw, rec, before, outcome)
                outcome.status = "failed" if outcome.message else "done"
            except StopRequested:
                self._stopped(hw.arm, rec, outcome)
            except ArmHaltedError as exc:
                if self.stop.is_set():
                    self._stopped(hw.arm, rec, outcome)
                else:  # halted by someone else (the service shutting down)
                    outcome.message = str(exc)
                    self._event(rec, "interrupted", f"{exc}; resume to continue")
            except (ArmFaultError, TrackerConnectionError) as exc:
                self._hold(hw.arm)
                outcome.message = str(exc)
                self._event(rec, "interrupted", f"{exc}; the arm holds; resume to continue")
            except REPORTED as exc:  # e.g. too few poses left to calibrate, a target refused
                self._hold(hw.arm)
                outcome.status, outcome.message = "failed", str(exc)
                self._event(rec, "failed", str(exc))
            except Exception as exc:  # a bug must still leave the arm holding and the file whole
                self._hold(hw.arm)
                outcome.status, outcome.message = "failed", f"internal error: {exc!r}"
                self._event(rec, "failed", outcome.message)
            finally:
                self._arm = None
            phase = outcome.status if outcome.status in ("done", "failed") else "interrupted"
            outcome.status = phase
            report, self._unreported = self._unreported, None
            if report is not None:  # calibrated, then cut short: reported now it says how
                try:
                    report()
                except OSError as exc:  # the calibration is still in the recording
                    self.echo(f"warning: the report could not be written: {exc}")
            self._progress(phase, outcome.poses_measured, work.planned)
        return outcome

    def _stopped(self, arm: Arm, rec: CampaignRecorder, outcome: Outcome) -> None:
        """A stop request ended the run: make sure the arm holds (a stop that came while no move
        ran found nothing to quick-stop), and say the campaign can be resumed."""
        self._hold(arm)
        outcome.message = "stopped on request; resume to continue"
        self._event(rec, "interrupted", outcome.message)

    def _acquire(
        self,
        hw: Hardware,
        rec: CampaignRecorder,
        q_plan: FloatArray,
        split: list[str],
        done: set[int],
        outcome: Outcome,
    ) -> None:
        total = len(q_plan)
        criteria = self.plan.sampling.criteria()
        self._resumed_at = next((i for i in range(total) if i not in done), total)
        self._approach.start(hw.arm.read_positions().q_deg)  # resumed: from where it stands
        for index in range(total):
            if index in done:
                continue
            if self.stop.is_set():
                raise StopRequested
            measured = self._measure_pose(hw, rec, index, q_plan[index], criteria)
            if measured is None:
                outcome.skipped.append(index)
                self._event(rec, "pose-skipped", f"pose {index}: {self._last_error}", index)
            else:
                state, sample = measured
                approach = self._approach.directions()
                rec.pose(PoseRecord.measured(index, state, sample, split[index], approach))
                outcome.poses_measured += 1
            self._progress("acquiring", index + 1, total)

    def _measure_pose(
        self,
        hw: Hardware,
        rec: CampaignRecorder,
        index: int,
        q: FloatArray,
        criteria: SamplingCriteria,
    ) -> tuple[JointState, PoseSample] | None:
        """Move, settle, sample; retried per plan. None: this pose could not be measured."""
        for _attempt in range(self.plan.sampling.retries + 1):
            try:
                move_to_pose(hw, q, self.plan, self._approach.move)
            except ArmCollisionError as exc:
                if self.plan.motion.on_collision != "skip-pose":
                    raise
                # The driver has quick-stopped the arm; reset the drives and go on without it.
                self._event(rec, "collision", f"{exc}; drives reset, pose skipped", index)
                hw.arm.recover()
                self._approach.start(hw.arm.read_positions().q_deg)  # stopped on the way
                self._last_error = str(exc)
                return None
            state = settle(hw.arm, self.plan, self.stop)
            self._approach.arrived(state.q_deg)
            frames = collect_frames(
                hw.tracker, criteria.frames, criteria.timeout_s, self.stop.is_set
            )
            for message in payloads.tracker_frames(frames):
                rec.write("/tracker/frames", message)
            if self.stop.is_set():  # the frames so far are kept; the pose is measured on resume
                raise StopRequested
            try:
                sample = summarise_frames(frames, hw.base, criteria)
            except (InsufficientFramesError, TrackerError) as exc:
                self._last_error = str(exc)
                continue
            spread = self.plan.sampling.too_spread(sample)
            if spread is not None:
                self._last_error = spread
                continue
            joints = payloads.joint_state(state)
            rec.write("/katana/joints", joints)
            rec.write("/tf", payloads.frame_transform(sample))
            self.telemetry.publish("state/joints", joints)
            return state, sample
        return None

    def _finish(
        self, hw: Hardware, rec: CampaignRecorder, before: ArmModel, outcome: Outcome
    ) -> None:
        """Calibrate from every recorded pose, write back per plan, verify, report."""
        rec.flush()
        recording = read_recording(*sorted(self.directory.glob("campaign-*.mcap")))
        data, labels = measurements_from_recording(recording, self.plan)
        result = outcome.result = calibrate(self.plan, data, labels, before)
        calibration = result.to_json()
        rec.write("/calibration/result", calibration)
        self.telemetry.publish("calibration/result", calibration)
        self._event(rec, "calibrated", improvement_text(result))
        report = functools.partial(
            write_report, self.directory, self.plan, outcome, data, labels, before, hw.arm,
            recording.topic("/campaign/events"),
        )  # fmt: skip
        try:
            self._write_back_and_verify(hw, rec, before, outcome)
        except BaseException:
            # Cut short once calibrated (a stop, a fault, a failed verification): the report is
            # written as the run ends, saying how; what it ended with replaces outcome.message,
            # the write-back's until now.
            self._unreported = functools.partial(report, write_back_message=outcome.message)
            raise
        report()
        if outcome.message:  # ended, but not done: what --resume of it says
            self._event(rec, "failed", outcome.message)
        self._event(rec, "finished", f"report: {self.directory / 'report.md'}")

    def _write_back_and_verify(
        self, hw: Hardware, rec: CampaignRecorder, before: ArmModel, outcome: Outcome
    ) -> None:
        """After calibrating: ISO 9283 with the old model, write back, verify (the written model
        put back if it is worse), ISO 9283 with the new model, each as the plan says."""
        if self.stop.is_set():
            raise StopRequested
        if self.plan.verification.iso9283:  # the arm as it was, before anything is written
            self._iso9283(hw, rec, "old", before, outcome)
        event = functools.partial(self._event, rec)
        earlier = self._earlier.topic("/arm/parameters")
        model = write_back(
            hw.arm, self.plan, self.campaign_id, earlier, rec, before, outcome, event
        )
        if self.stop.is_set():  # the write-back (if any) is whole; verification runs on resume
            raise StopRequested
        if self.plan.verification.enabled:
            self._progress("verifying", outcome.poses_measured, outcome.poses_planned)
            v = self.plan.verification
            targets = verification_targets(v.count, v.seed, self.plan, hw.arm.joint_limits_deg)
            models = {"new": model, "old": before}
            outcome.verification = verify(hw, targets, models, self.plan, rec, self.stop)
            self._event(rec, "verified", outcome.verification.summary())
            backup = self.directory / "params-before.yaml"
            put_back(hw.arm, backup, rec, before, outcome, event)
        if self.plan.verification.iso9283 and outcome.rejected is None:
            self._iso9283(hw, rec, "new", model, outcome)

    def _iso9283(
        self,
        hw: Hardware,
        rec: CampaignRecorder,
        model: str,
        arm_model: ArmModel,
        outcome: Outcome,
    ) -> None:
        """The ISO 9283 test commanded with ``arm_model``, resumed where an earlier run left
        it."""
        test = plan_iso_test(self.plan, hw.arm.joint_limits_deg, arm_model, model)
        rec.flush()
        done = len(attained_records(self._recorded(ISO_TOPIC), model))
        total = len(test.steps)
        if done < total:
            self._event(rec, "iso9283", f"{model} model: {total} poses, {done} already measured")

        def progress(n: int, what: str) -> None:
            if self.iso9283_only:  # the test's poses are what this run measures
                outcome.poses_measured = n
            self._progress(f"iso9283 {model}: {what}", n, total)

        run_iso_test(hw, test, self.plan, rec, done, progress, self.stop)
        outcome.iso9283[model] = write_iso_outputs(self.directory, test, self._recorded(ISO_TOPIC))

    # -- helpers -----------------------------------------------------------------------------

    def _recorded(self, topic: str) -> list[dict[str, Any]]:
        """Every message on ``topic`` in this campaign's segments so far (flushed)."""
        return self._read_earlier().topic(topic)

    def _read_earlier(self) -> Recording:
        segments = sorted(self.directory.glob("campaign-*.mcap"))
        return read_recording(*segments) if segments else Recording([])

    def _hold(self, arm: Arm) -> None:
        """Quick-stop again, in case the fault came from outside the driver's moves."""
        try:
            arm.stop()
        except (ArmFaultError, OSError, RuntimeError) as exc:
            self.echo(f"warning: quick stop after the fault failed too: {exc}")

    def _event(
        self, rec: CampaignRecorder, kind: str, message: str, pose_index: int | None = None
    ) -> None:
        if kind in ("pose-skipped", "interrupted", "failed", "not-written"):
            self._last_error = message
        event = payloads.campaign_event(kind, message, pose_index, self.campaign_id)
        rec.event(event)
        self.telemetry.publish("campaign/events", event)

    def _planning(self, message: str) -> None:
        """Progress while the poses are planned (a 1000-pose plan takes a minute or more)."""
        self._progress(f"planning: {message}", 0, self.plan.poses.count)

    def _progress(self, phase: str, pose: int, poses: int) -> None:
        elapsed = time.monotonic() - self._started
        # The rate of this run only: a resumed campaign starts with poses it did not measure now.
        fresh = pose - self._resumed_at
        eta = elapsed / fresh * (poses - pose) if fresh > 0 and phase == "acquiring" else None
        payload = payloads.campaign_progress(
            self.campaign_id, phase, pose, poses, elapsed, eta, self._last_error
        )
        self.telemetry.publish("campaign/progress", payload)
        if self.on_progress is not None:
            self.on_progress(payload)
