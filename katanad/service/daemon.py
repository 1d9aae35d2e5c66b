"""The service: one robot's bus and tracker, its Zenoh face, and at most one campaign at a time.

Threads: the **main loop** owns all state. It answers queries (polled from the queryables' FIFO
channels, so no Zenoh callback ever does work), publishes joint states and tracker poses while no
campaign runs, pings the systemd watchdog and handles SIGTERM. A campaign runs on one **worker
thread** with the service's hardware and telemetry; while it runs the periodic publishers are
paused, so the bus never sees the publisher's SYNC reads between the campaign's moves (the
campaign publishes ``state/joints`` itself, during its moves and at each pose).

Keys (docs/ARCHITECTURE.md §9, docs/LAB.md): ``katana/<robot>/state/joints``, ``.../tracker/pose``,
``.../campaign/{progress,events}``, ``.../calibration/result``; queryable ``.../status``;
liveliness token ``.../alive``; with ``control.enabled``: queryables ``.../control/start`` (payload:
plan YAML) and ``.../control/abort`` (payload ``{"campaign_id": "<id>" | "all"}``), answered as
``katanad.service.queries`` says.

The service's other jobs live next to it: ``logs`` (the log lines), ``queries`` (the Zenoh
queryables), ``admission`` (what a remote start may run), ``worker`` (the campaign thread),
``status`` (the status reply's parts); every payload is built by ``katanad.payloads``.
"""

from __future__ import annotations

import contextlib
import logging
import time
from pathlib import Path
from typing import Any

import can
import numpy as np
import zenoh

from katanad import payloads
from katanad.arm import Arm, JointState, StoredModel
from katanad.campaign.directory import campaign_directory, prepare_directory
from katanad.campaign.hardware import Hardware, connect
from katanad.campaign.lock import RobotLock
from katanad.drivers.errors import ArmFaultError
from katanad.drivers.tracker import TrackerError
from katanad.errors import FaultError, InputError
from katanad.interchange.yaml_input import load_yaml
from katanad.live.session import Live, start_live
from katanad.service.admission import abort_target, admit
from katanad.service.check_worker import CheckWorker
from katanad.service.config import ServiceConfig
from katanad.service.notify import Notifier
from katanad.service.queries import Handler, Queries, payload_text
from katanad.service.status import (
    RememberingTelemetry,
    arm_status,
    bus_name,
    campaign_status,
    tracker_name,
    tracker_ok,
    tracker_status,
)
from katanad.service.worker import CampaignWorker
from katanad.telemetry import key, open_session

log = logging.getLogger("katanad.service")

_TICK_S = 0.02  # the longest the main loop sleeps: query latency, signal latency


class Service:
    """``katanad serve``: ``run()`` until ``request_stop()`` (SIGTERM) or a bus fault."""

    def __init__(self, config: ServiceConfig, notifier: Notifier | None = None) -> None:
        self.config = config
        self.robot = config.robot
        self.notifier = notifier or Notifier()
        # A plain flag, set from the signal handler: an Event's lock taken in a handler can
        # deadlock against the main thread that was interrupted inside Event.wait().
        self._stopping = False
        self._stop_reason = ""
        self._stop_at: float | None = None
        self._started = time.monotonic()
        self._phase = "starting"
        self._running: CampaignWorker | CheckWorker | None = None
        self._last: dict[str, Any] | None = None
        self._tracker_state: dict[str, Any] = {"state": "unknown", "error": None}
        self._bus_error: str | None = None
        self._state: JointState | None = None  # the main loop's last own read of the joints
        self._model: StoredModel | None = (
            None  # what the arm holds, read at start and after a campaign
        )
        self._hw: Hardware | None = None
        self._telemetry: RememberingTelemetry | None = None

    # -- lifecycle ---------------------------------------------------------------------------

    def request_stop(self, reason: str = "SIGTERM") -> None:
        """Safe from a signal handler (takes no lock): the main loop notices within one tick."""
        self._stop_reason = reason
        self._stop_at = time.monotonic()
        self._stopping = True

    def run(self) -> int:
        prepare_directory(self.config.data_directory)
        self._set_phase("connecting to bus and tracker")
        with contextlib.ExitStack() as stack:
            stack.enter_context(RobotLock(self.robot, self.config.bus))
            try:
                hw = stack.enter_context(connect(self.config.hardware_plan()))
            except (ArmFaultError, TrackerError) as exc:
                raise FaultError(f"cannot bring up the hardware: {exc}") from None
            self._hw = hw
            try:  # up means answering: one joint state, the model it holds, one tracker frame
                state = hw.arm.read_positions()
                self._model = hw.arm.read_model()
                frame = hw.tracker.next_frame(self.config.tracker.timeout_s)
            except (ArmFaultError, TrackerError) as exc:
                raise FaultError(f"cannot bring up the hardware: {exc}") from None
            self._tracker_state = tracker_ok(frame)
            log.info(
                "bus up (%s), arm at %s deg; tracker up (%s)",
                bus_name(self.config),
                np.round(state.q_deg, 2).tolist(),
                tracker_name(self.config),
            )
            live = self._live()
            stack.callback(live.close)
            session = open_session(self.config.zenoh, self.config.zenoh.config_file)
            stack.callback(session.close)  # closed last of the Zenoh objects (LIFO)
            telemetry = RememberingTelemetry(session, self.robot, live.sinks)
            stack.callback(telemetry.close)
            self._telemetry = telemetry
            telemetry.publish("state/joints", payloads.joint_state(state))
            handlers: dict[str, Handler] = {"status": lambda _query: self.status()}
            if self.config.control_enabled:
                handlers.update(
                    {
                        "control/start": self._start,
                        "control/check": self._check,
                        "control/abort": self._abort,
                    }
                )
            queries = Queries(session, self.robot, handlers, telemetry)
            stack.callback(queries.close)
            token = session.liveliness().declare_token(key(self.robot, "alive"))
            stack.callback(token.undeclare)
            log.info(
                "zenoh %s listening on %s; keys %s; control %s",
                self.config.zenoh.mode,
                ", ".join(self.config.zenoh.listen) or "nothing",
                key(self.robot, "**"),
                "enabled" if self.config.control_enabled else "disabled",
            )
            self.notifier.ready(self._idle_status())
            self._phase = "idle"
            log.info("ready: %s", self._idle_status())
            code = self._loop(hw, queries)
            self._shutdown(hw)
        log.info(
            "stopped%s",
            f" {time.monotonic() - self._stop_at:.1f} s after {self._stop_reason}"
            if self._stop_at
            else "",
        )
        return code

    def _loop(self, hw: Hardware, queries: Queries) -> int:
        joints_period = 1.0 / self.config.service.joint_state_hz
        tracker_hz = self.config.service.tracker_pose_hz
        tracker_period = 1.0 / tracker_hz if tracker_hz > 0 else None
        watchdog = self.notifier.watchdog_interval_s
        now = time.monotonic()
        next_joints, next_tracker, next_watchdog = now + joints_period, now, now
        while not self._stopping:
            now = time.monotonic()
            if watchdog is not None and now >= next_watchdog:
                self.notifier.watchdog()
                next_watchdog = now + watchdog
            queries.serve()
            self._reap(hw)
            if self._running is None:
                if now >= next_joints:
                    next_joints = now + joints_period
                    try:
                        self._publish_joints(hw.arm)
                    except (ArmFaultError, can.CanError, OSError) as exc:
                        self._bus_error = str(exc)
                        log.error("bus fault: %s; exiting so the service restarts", exc)
                        self.notifier.status(f"bus fault: {exc}")
                        return 1
                if tracker_period is not None and now >= next_tracker:
                    next_tracker = now + tracker_period
                    self._publish_tracker(hw)
            deadlines = [next_joints, next_tracker if tracker_period else next_joints]
            if watchdog is not None:
                deadlines.append(next_watchdog)
            time.sleep(max(0.0, min(_TICK_S, min(deadlines) - time.monotonic())))
        return 0

    def _shutdown(self, hw: Hardware) -> None:
        """SIGTERM: the campaign halts the arm at once and closes its recording, then the service
        makes sure the arm holds. A campaign that does not end in the grace time gets a quick
        stop from here."""
        running = self._running
        self._phase = "stopping"
        what = f"campaign {running.campaign_id}" if running else "no campaign"
        self.notifier.stopping(f"stopping ({self._stop_reason or 'fault'}): {what}")
        log.info("stopping (%s): %s running", self._stop_reason or "fault", what)
        if running is not None and running.alive():
            running.abort()
            running.join(self.config.service.shutdown_grace_s)
            if running.alive():
                log.warning("campaign still busy after the grace time: quick stop now")
                # Latched: the campaign thread's next move is refused, not a lifted stop.
                self._quick_stop(hw.arm, latch=True)
                running.join(5.0)
            else:
                log.info("campaign %s: recording closed", running.campaign_id)
            self._reap(hw)
        self._quick_stop(hw.arm)

    # -- periodic publishers -----------------------------------------------------------------

    def _publish_joints(self, arm: Arm) -> None:
        assert self._telemetry is not None
        self._state = arm.read_positions()
        self._telemetry.publish("state/joints", payloads.joint_state(self._state))

    def _publish_tracker(self, hw: Hardware) -> None:
        assert self._telemetry is not None
        try:  # a short wait: the main loop also answers queries and feeds the watchdog
            frame = hw.tracker.next_frame(min(1.0, self.config.tracker.timeout_s))
        except TrackerError as exc:
            if self._tracker_state["state"] != "error":
                log.warning("tracker: %s", exc)
                self.notifier.status(f"tracker error: {exc}")
            self._tracker_state = {"state": "error", "error": str(exc)}
            return
        if self._tracker_state["state"] == "error":
            log.info("tracker back")
            self.notifier.status(self._idle_status())
        self._tracker_state = tracker_ok(frame)
        self._telemetry.publish("tracker/pose", payloads.tracker_frames([frame])[0])

    # -- queries -----------------------------------------------------------------------------

    def status(self) -> dict[str, Any]:
        """``katanad.ServiceStatus``: the reply to ``katana/<robot>/status``."""
        assert self._hw is not None and self._telemetry is not None and self._model is not None
        now = time.monotonic()
        arm = self._hw.arm
        idle = self._running is None
        return payloads.service_status(
            robot=self.robot,
            state=self._phase,
            uptime_s=now - self._started,
            bus_kind=self.config.bus.kind,
            bus_at=bus_name(self.config),
            bus_error=self._bus_error,
            heartbeats=arm.heartbeats(),
            heartbeat_limit_s=3 * arm.settings.heartbeat_ms / 1000.0,
            arm=arm_status(
                self._telemetry.latest("state/joints"), self._state if idle else None, now
            ),
            tracker=tracker_status(self._tracker_state, self.config, now),
            model=self._model,
            campaign=campaign_status(self._running, self._last),
            control_enabled=self.config.control_enabled,
            data_directory=str(self.config.data_directory),
        )

    def _start(self, query: zenoh.Query) -> dict[str, Any]:
        return self._admit(query, "control/start", CampaignWorker, self.robot, "campaign")

    def _check(self, query: zenoh.Query) -> dict[str, Any]:
        """The arm check of a plan (``katanad check``), admitted as a start is."""
        return self._admit(query, "control/check", CheckWorker, f"{self.robot}-check", "check")

    def _admit(
        self,
        query: zenoh.Query,
        name: str,
        worker: type[CampaignWorker | CheckWorker],
        prefix: str,
        phase: str,
    ) -> dict[str, Any]:
        """Start ``worker`` on the plan the query carries, admitted as every remote plan is,
        in a new directory ``prefix-<stamp>`` of its output directory. One at a time."""
        if self._running is not None:
            running = self._running.campaign_id
            return payloads.control_refused(
                f"campaign {running} is running; one campaign at a time (abort it first)",
                1,
                running,
            )
        text = payload_text(query)
        if not text.strip():
            raise InputError(
                f"plan: none given; {name} takes a plan YAML naming this service's robot "
                f"(robot: {self.robot})"
            )
        plan, notes = admit(load_yaml(text, "plan"), self.config)
        directory = campaign_directory(Path(plan.output.directory), prefix)
        prepare_directory(directory)
        assert self._hw is not None and self._telemetry is not None
        self._running = worker(plan, directory, self._hw, self._telemetry, self.notifier)
        self._phase = phase
        self._running.start()
        log.info("%s %s started over zenoh in %s", phase, directory.name, directory)
        return payloads.control_accepted(directory.name, directory=str(directory), notes=notes)

    def _abort(self, query: zenoh.Query) -> dict[str, Any]:
        wanted = abort_target(payload_text(query))
        running = self._running
        if running is None:
            return payloads.control_refused("no campaign is running", 1)
        campaign_id = running.campaign_id
        if wanted not in ("all", campaign_id):
            return payloads.control_refused(
                f"campaign {wanted} is not running (running: {campaign_id})", 1, campaign_id
            )
        running.abort()
        log.info("campaign %s: abort requested over zenoh", campaign_id)
        self.notifier.status(f"campaign {campaign_id}: aborting")
        return payloads.control_accepted(
            campaign_id,
            message="the arm is quick-stopped and holds; the campaign ends resumable",
        )

    # -- the campaign's end ------------------------------------------------------------------

    def _reap(self, hw: Hardware) -> None:
        running = self._running
        if running is None or running.alive():
            return
        self._running = None
        if running.aborted:
            self._quick_stop(hw.arm)
        if not self._stopping:  # shutting down: nobody will ask any more
            with contextlib.suppress(ArmFaultError):
                self._model = hw.arm.read_model()  # the calibration stamp/id the arm now holds
        self._last = last = running.summary()
        self._phase = "idle"
        log.info(
            "campaign %s ended: %s%s",
            running.campaign_id,
            last["status"],
            f" ({last['message']})" if last["message"] else "",
        )
        self.notifier.status(f"idle; campaign {running.campaign_id}: {last['status']}")

    def _live(self) -> Live:
        """The live view (``live.enabled``): the arm, the tracker and every campaign's topics,
        the URDF of the model the arm holds; none otherwise."""
        live = self.config.live
        if not live.enabled:
            return Live()
        shown = start_live(
            live.host,
            live.port,
            self.config.hardware_plan(),
            live.max_clients,
            log.info,
            None if live.assets is None else Path(live.assets),
        )
        if shown.view is not None and self._model is not None:
            shown.view.model("read", self._model.params, "read when the service started")
        return shown

    def _quick_stop(self, arm: Arm, latch: bool = False) -> None:
        try:
            arm.halt() if latch else arm.stop()
        except (ArmFaultError, OSError, RuntimeError) as exc:
            log.error("quick stop failed: %s", exc)
            return
        with contextlib.suppress(ArmFaultError):
            state = self._state = arm.read_positions()
            holding = state.holding
            log.info(
                "arm holding at %s deg (quick stop %s)",
                np.round(state.q_deg, 2).tolist(),
                "active" if holding else "not confirmed",
            )
            if self._telemetry is not None:
                self._telemetry.publish("state/joints", payloads.joint_state(state))

    def _idle_status(self) -> str:
        tracker = self._tracker_state["state"]
        return f"idle: bus ok, tracker {tracker}, control {'on' if self.config.control_enabled else 'off'}"

    def _set_phase(self, phase: str) -> None:
        self._phase = phase
        self.notifier.status(phase)
        log.info("%s", phase)
