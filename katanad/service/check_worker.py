"""The service's check worker: ``control/check`` runs the arm check (``katanad.campaign.check``)
of a plan on the service's hardware, on its own thread, as ``katanad check`` does from a
terminal. It moves each joint a few degrees and writes nothing to the arm.

It stands where a campaign worker stands: one at a time, the same admission, the same
``control/abort`` (the arm quick-stops and holds), progress on ``.../campaign/progress`` with
phase ``check``, and its verdict (``check.md``, ``check.json``) in its own directory under the
service's data directory. What the main loop reads (``progress``, ``aborted``) is replaced
whole, never mutated in place.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

from katanad import payloads
from katanad.campaign.check import CheckRun, run_check, write_check
from katanad.campaign.hardware import Hardware
from katanad.campaign.stop import StopRequested
from katanad.drivers.errors import ArmFaultError, ArmHaltedError
from katanad.errors import REPORTED
from katanad.plan import Plan
from katanad.service.notify import Notifier
from katanad.service.worker import ThreadWorker
from katanad.telemetry import CampaignTelemetry, moving_joints

log = logging.getLogger("katanad.service")


class CheckWorker(ThreadWorker):
    """The check in progress (or just ended, until the main loop has reaped it)."""

    def __init__(
        self,
        plan: Plan,
        directory: Path,
        hw: Hardware,
        telemetry: CampaignTelemetry,
        notifier: Notifier,
    ) -> None:
        self.plan, self.directory = plan, directory
        self.campaign_id = directory.name
        self.started = time.monotonic()
        self.progress: dict[str, Any] = {"phase": "check", "pose": 0, "poses": None}
        self.result: CheckRun | None = None
        self.error: str | None = None
        self.aborted = False
        self._stop = threading.Event()
        self._hw, self._telemetry = hw, telemetry
        super().__init__(f"check {self.campaign_id}", f"check-{directory.name}", notifier)

    def abort(self) -> None:
        """The arm quick-stops and holds; the check ends. Safe from any thread."""
        self.aborted = True
        self._stop.set()
        self._hw.arm.request_halt()

    def summary(self) -> dict[str, Any]:
        """The ended check as the status reply's ``campaign.last`` reports it."""
        result = self.result
        message: str | None
        if result is not None:
            status = "done" if result.passed else "failed"
            message = "the arm check passed" if result.passed else "; ".join(result.problems)
        else:
            status = "interrupted" if self.aborted else "failed"
            message = self.error
        return {
            "id": self.campaign_id,
            "directory": str(self.directory),
            "status": status,
            "aborted": self.aborted,
            "poses_measured": int(self.progress.get("pose", 0)),
            "poses_planned": self.progress.get("poses"),
            "written": False,  # a check never writes to the arm
            "message": message,
        }

    def _on_progress(self, done: int, total: int, what: str) -> None:
        self.progress = {"phase": "check", "pose": done, "poses": total - 1, "what": what}
        self._telemetry.publish(
            "campaign/progress",
            payloads.campaign_progress(
                self.campaign_id, "check", done, total - 1, time.monotonic() - self.started,
                None, None,
            ),
        )  # fmt: skip

    def _event(self, kind: str, message: str) -> None:
        log.info("check %s: %s", self.campaign_id, message)
        self._telemetry.publish(
            "campaign/events",
            payloads.campaign_event(kind, message, None, self.campaign_id, stamp=time.time()),
        )

    def _work(self) -> None:
        arm = self._hw.arm
        try:
            if arm.halted:  # latched by an earlier stop: this start lifts it, as a campaign's
                arm.recover()
            if arm.needs_homing():
                arm.home()
            watched = replace(self._hw, on_state=moving_joints(self._telemetry))
            result = run_check(watched, self.plan, self._stop, self._on_progress)
            write_check(self.directory, result, self.plan)
            self.result = result
            if result.passed:
                self._event("checked", f"the arm check passed ({result.duration_s:.0f} s)")
            else:
                self._event("check-failed", f"the arm check failed: {'; '.join(result.problems)}")
        except (StopRequested, ArmHaltedError) as exc:
            self.error = (
                "check stopped on request; the arm holds where it stopped"
                if self._stop.is_set()
                else str(exc)
            )
            self._event("interrupted", self.error)
        except REPORTED as exc:
            self._hold()
            self.error = str(exc)
            self._event("failed", self.error)
        except Exception as exc:  # a bug must still leave the arm holding
            log.exception("check %s crashed", self.campaign_id)
            self._hold()
            self.error = f"internal error: {exc!r}"
            self._event("failed", self.error)

    def _hold(self) -> None:
        try:
            self._hw.arm.stop()
        except (ArmFaultError, OSError, RuntimeError) as exc:
            log.error("check %s: quick stop failed: %s", self.campaign_id, exc)
