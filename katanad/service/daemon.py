"""The service: one robot's bus and tracker, its Zenoh face, and at most one campaign at a time.

Threads: the **main loop** owns all state. It answers queries (polled from the queryables' FIFO
channels, so no Zenoh callback ever does work), publishes joint states and tracker poses while no
campaign runs, pings the systemd watchdog and handles SIGTERM. A campaign runs on one **worker
thread** with the service's hardware and telemetry; while it runs the periodic publishers are
paused, so the bus never sees the publisher's SYNC reads between the campaign's moves (the
campaign publishes ``state/joints`` after each pose itself).

Keys (DESIGN.md section 9): ``katana/<robot>/state/joints``, ``.../tracker/pose``,
``.../campaign/{progress,events}``, ``.../calibration/result``; queryable ``.../status``;
liveliness token ``.../alive``; with ``control.enabled``: queryables ``.../control/start`` (payload:
plan YAML) and ``.../control/abort`` (payload ``{"campaign_id": "<id>" | "all"}``). Replies are
JSON: ``{"ok": true, "campaign_id": ...}`` or ``{"ok": false, "error": "..."}``, each on the
queryable's own key, so a wildcard query tells who answered.

Control moves the arm, so it acts only on a request addressed to it: a query on the control key
itself (no wildcard: ``katana/**`` is what discovery tools send) with a well-formed payload. A
wildcard query gets no answer from the control keys (discovery sees ``status`` only); a
malformed request on the exact key is refused, changes nothing, and is logged and published on
``.../campaign/events`` (kind ``refused``).
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import os
import sys
import threading
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import can
import numpy as np
import zenoh

from katanad import __version__
from katanad.campaign.hardware import Hardware, arm_settings, connect
from katanad.campaign.lock import RobotLock
from katanad.campaign.poses import plan_poses
from katanad.campaign.runner import Campaign, Outcome, prepare_directory
from katanad.drivers.katana.arm import JointState, KatanaArm
from katanad.drivers.katana.cia402 import Status
from katanad.drivers.katana.errors import BusError
from katanad.drivers.tracker import TrackerError, TrackerFrame
from katanad.errors import REPORTED, FaultError, InputError, exit_code
from katanad.interchange.yaml_input import check_size, load_yaml
from katanad.plan import Plan, validate
from katanad.service.config import ServiceConfig
from katanad.service.notify import Notifier
from katanad.telemetry import CampaignTelemetry, key, open_session

log = logging.getLogger("katanad.service")

_TICK_S = 0.02  # the longest the main loop sleeps: query latency, signal latency


def configure_logging(level: int = logging.INFO) -> None:
    """One line per record on stderr. Under systemd (``$JOURNAL_STREAM``) each line starts with
    its syslog priority (``<6>``) and carries no timestamp: journald adds both."""
    journal = bool(os.environ.get("JOURNAL_STREAM"))

    class _Formatter(logging.Formatter):
        def format(self, record: logging.LogRecord) -> str:
            line = super().format(record).replace("\n", " | ")
            if not journal:
                return line
            priority = {
                logging.DEBUG: 7,
                logging.INFO: 6,
                logging.WARNING: 4,
                logging.ERROR: 3,
                logging.CRITICAL: 2,
            }.get(record.levelno, 6)
            return f"<{priority}>{line}"

    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(
        _Formatter("%(message)s" if journal else "%(asctime)s %(levelname)s %(message)s")
    )
    root = logging.getLogger("katanad")
    root.handlers[:] = [handler]
    root.setLevel(level)
    root.propagate = False


class _Telemetry(CampaignTelemetry):
    """The campaign publishers, remembering the last payload of each key for the status reply."""

    def __init__(self, session: zenoh.Session, robot: str) -> None:
        super().__init__(session, robot)
        self.last: dict[str, tuple[float, dict[str, Any]]] = {}
        self._lock = threading.Lock()

    def publish(self, suffix: str, payload: Mapping[str, Any]) -> None:
        super().publish(suffix, payload)
        with self._lock:
            self.last[suffix] = (time.monotonic(), dict(payload))

    def latest(self, suffix: str) -> tuple[float, dict[str, Any]] | None:
        with self._lock:
            return self.last.get(suffix)


@dataclasses.dataclass
class _Running:
    """The campaign in progress (or just ended, until the main loop has reaped it)."""

    campaign: Campaign
    thread: threading.Thread
    started: float
    progress: dict[str, Any] = dataclasses.field(default_factory=dict)
    outcome: Outcome | None = None
    error: str | None = None
    aborted: bool = False


def joint_payload(state: JointState) -> dict[str, Any]:
    """``katanad.JointState``."""
    return {
        "q_deg": state.q_deg.tolist(),
        "encoder": [int(c) for c in state.counts],
        "moving": not state.target_reached,
        "stamp": time.time(),
    }


def tracker_payload(frame: TrackerFrame) -> dict[str, Any]:
    """``katanad.TrackerFrame``."""
    pose = None
    if frame.valid:
        from scipy.spatial.transform import Rotation

        pose = {
            "position_mm": frame.position.tolist(),
            "quaternion": Rotation.from_matrix(frame.rotation).as_quat(scalar_first=True).tolist(),
            "rms_mm": float(frame.rms_mm),
        }
    markers = (
        None
        if frame.markers is None
        else [m.tolist() if np.all(np.isfinite(m)) else None for m in frame.markers]
    )
    return {
        "frame": int(frame.frame),
        "valid": bool(frame.valid),
        "pose": pose,
        "markers_mm": markers,
        "stamp": float(frame.timestamp),
    }


def _nmt_name(state: int) -> str:
    return {0: "boot-up", 4: "stopped", 5: "operational", 127: "pre-operational"}.get(
        state, f"state {state}"
    )


def _node_name(node: int) -> str:
    return "gripper" if node == 6 else f"joint {node}"


def _reply(query: zenoh.Query, own_key: str, payload: Mapping[str, Any]) -> None:
    """Answer on the queryable's own key, not the query's: replies to ``katana/*/status`` from
    two robots then differ by key, and consolidation cannot merge them into one."""
    try:
        query.reply(own_key, json.dumps(payload), encoding=zenoh.Encoding.APPLICATION_JSON)
    except zenoh.ZError as exc:  # the querier gave up (timeout): nothing to tell it any more
        log.warning("reply to %s on %s not delivered: %s", query.key_expr, own_key, exc)
    finally:
        query.drop()


def _payload_text(query: zenoh.Query) -> str:
    """The query's payload as text ('' for none)."""
    if query.payload is None:
        return ""
    data = query.payload.to_bytes()
    check_size(len(data), "request")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        raise InputError("request: the payload is not UTF-8 text") from None


def _confined(data: Path, given: str) -> Path | None:
    """The real path ``given`` names (relative to ``data``, or absolute), symlinks resolved; None
    if that is outside ``data``. Real, not lexical: a symlink under ``data`` may point anywhere."""
    real = Path(os.path.realpath(data / given))
    return real if real == data or data in real.parents else None


_ABORT_USAGE = 'send {"campaign_id": "<id>"} or {"campaign_id": "all"}'


def _abort_target(text: str) -> str:
    """The campaign an abort request names (an id, or ``all``); InputError unless well-formed."""
    if not text.strip():
        raise InputError(f"abort: no request given; {_ABORT_USAGE}")
    try:
        request = json.loads(text)
    except ValueError:
        raise InputError(f"abort: not JSON; {_ABORT_USAGE}") from None
    if not isinstance(request, dict):
        raise InputError(f"abort: expected a JSON object; {_ABORT_USAGE}")
    unknown = sorted(str(k) for k in request if k != "campaign_id")
    if unknown:
        raise InputError(f"abort: {unknown[0]}: unknown key (known: campaign_id)")
    target = request.get("campaign_id")
    if not isinstance(target, str) or not target:
        got = "nothing" if target is None else json.dumps(target)[:60]
        raise InputError(f'abort: campaign_id: expected a campaign id or "all", got {got}')
    return target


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
        self._running: _Running | None = None
        self._last: dict[str, Any] | None = None
        self._tracker_state: dict[str, Any] = {"state": "unknown", "error": None}
        self._bus_error: str | None = None
        self._state: JointState | None = None  # the main loop's last own read of the joints
        self._hw: Hardware | None = None
        self._telemetry: _Telemetry | None = None
        self._session: zenoh.Session | None = None

    # -- lifecycle ---------------------------------------------------------------------------

    def request_stop(self, reason: str = "SIGTERM") -> None:
        """Safe from a signal handler (takes no lock): the main loop notices within one tick."""
        self._stop_reason = reason
        self._stop_at = time.monotonic()
        self._stopping = True

    def run(self) -> int:
        data = self.config.data_directory
        prepare_directory(data)
        self._set_phase("connecting to bus and tracker")
        hardware_plan = self.config.hardware_plan()
        with contextlib.ExitStack() as stack:
            stack.enter_context(RobotLock(self.robot, self.config["bus"]))
            try:
                hw = stack.enter_context(connect(hardware_plan))
            except (BusError, TrackerError) as exc:
                raise FaultError(f"cannot bring up the hardware: {exc}") from None
            self._hw = hw
            try:  # up means answering: one joint state and one tracker frame
                state = hw.arm.read_positions()
                frame = hw.tracker.next_frame(self.config["tracker"]["timeout_s"])
            except (BusError, TrackerError) as exc:
                raise FaultError(f"cannot bring up the hardware: {exc}") from None
            self._tracker_ok(frame)
            log.info(
                "bus up (%s), arm at %s deg; tracker up (%s)",
                self._bus_name(),
                np.round(state.q_deg, 2).tolist(),
                self._tracker_name(),
            )
            session = open_session(self.config["zenoh"])
            stack.callback(session.close)  # closed last of the Zenoh objects (LIFO)
            self._session = session
            telemetry = _Telemetry(session, self.robot)
            stack.callback(telemetry.close)
            self._telemetry = telemetry
            telemetry.publish("state/joints", joint_payload(state))
            queryables = {"status": session.declare_queryable(key(self.robot, "status"))}
            if self.config.control_enabled:
                for name in ("control/start", "control/abort"):
                    queryables[name] = session.declare_queryable(key(self.robot, name))
            for queryable in queryables.values():
                stack.callback(queryable.undeclare)
            token = session.liveliness().declare_token(key(self.robot, "alive"))
            stack.callback(token.undeclare)
            log.info(
                "zenoh %s listening on %s; keys %s; control %s",
                self.config["zenoh"]["mode"],
                ", ".join(self.config["zenoh"]["listen"]) or "nothing",
                key(self.robot, "**"),
                "enabled" if self.config.control_enabled else "disabled",
            )
            self.notifier.ready(self._idle_status())
            self._phase = "idle"
            log.info("ready: %s", self._idle_status())
            code = self._loop(hw, queryables)
            self._shutdown(hw)
        log.info(
            "stopped%s",
            f" {time.monotonic() - self._stop_at:.1f} s after {self._stop_reason}"
            if self._stop_at
            else "",
        )
        return code

    def _loop(self, hw: Hardware, queryables: Mapping[str, Any]) -> int:
        joints_period = 1.0 / self.config["service"]["joint_state_hz"]
        tracker_hz = self.config["service"]["tracker_pose_hz"]
        tracker_period = 1.0 / tracker_hz if tracker_hz > 0 else None
        watchdog = self.notifier.watchdog_interval_s
        now = time.monotonic()
        next_joints, next_tracker, next_watchdog = now + joints_period, now, now
        while not self._stopping:
            now = time.monotonic()
            if watchdog is not None and now >= next_watchdog:
                self.notifier.watchdog()
                next_watchdog = now + watchdog
            self._serve(queryables)
            self._reap(hw)
            if self._running is None:
                if now >= next_joints:
                    next_joints = now + joints_period
                    try:
                        self._publish_joints(hw.arm)
                    except (BusError, can.CanError, OSError) as exc:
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
        what = f"campaign {running.campaign.campaign_id}" if running else "no campaign"
        self.notifier.stopping(f"stopping ({self._stop_reason or 'fault'}): {what}")
        log.info("stopping (%s): %s running", self._stop_reason or "fault", what)
        if running is not None and running.thread.is_alive():
            running.aborted = True
            running.campaign.request_stop()
            running.thread.join(self.config["service"]["shutdown_grace_s"])
            if running.thread.is_alive():
                log.warning("campaign still busy after the grace time: quick stop now")
                # Latched: the campaign thread's next move is refused, not a lifted stop.
                self._quick_stop(hw.arm, latch=True)
                running.thread.join(5.0)
            else:
                log.info("campaign %s: recording closed", running.campaign.campaign_id)
            self._reap(hw)
        self._quick_stop(hw.arm)

    # -- periodic publishers -----------------------------------------------------------------

    def _publish_joints(self, arm: KatanaArm) -> None:
        assert self._telemetry is not None
        self._state = arm.read_positions()
        self._telemetry.publish("state/joints", joint_payload(self._state))

    def _publish_tracker(self, hw: Hardware) -> None:
        assert self._telemetry is not None
        try:  # a short wait: the main loop also answers queries and feeds the watchdog
            frame = hw.tracker.next_frame(min(1.0, self.config["tracker"]["timeout_s"]))
        except TrackerError as exc:
            if self._tracker_state["state"] != "error":
                log.warning("tracker: %s", exc)
                self.notifier.status(f"tracker error: {exc}")
            self._tracker_state = {"state": "error", "error": str(exc)}
            return
        if self._tracker_state["state"] == "error":
            log.info("tracker back")
            self.notifier.status(self._idle_status())
        self._tracker_ok(frame)
        self._telemetry.publish("tracker/pose", tracker_payload(frame))

    def _tracker_ok(self, frame: TrackerFrame) -> None:
        self._tracker_state = {
            "state": "ok",
            "error": None,
            "frame": int(frame.frame),
            "valid": bool(frame.valid),
            "reason": frame.reason or None,
            "at": time.monotonic(),
        }

    # -- queries -----------------------------------------------------------------------------

    def _serve(self, queryables: Mapping[str, Any]) -> None:
        handlers: dict[str, Callable[[zenoh.Query], dict[str, Any]]] = {
            "status": lambda q: self.status(),
            "control/start": self._start,
            "control/abort": self._abort,
        }
        for name, queryable in queryables.items():
            own_key = key(self.robot, name)
            while (query := queryable.try_recv()) is not None:
                if name != "status" and str(query.key_expr) != own_key:
                    self._unaddressed(name, query)
                    continue
                try:
                    payload = handlers[name](query)
                except REPORTED as exc:
                    payload = {"ok": False, "error": str(exc), "exit_code": exit_code(exc)}
                except Exception as exc:  # a bug must not take the service down mid-campaign
                    log.exception("%s query failed", name)
                    payload = {"ok": False, "error": f"internal error: {exc!r}", "exit_code": 1}
                if name != "status" and not payload["ok"]:
                    self._refused(name, payload["error"])
                _reply(query, own_key, payload)

    def _unaddressed(self, name: str, query: zenoh.Query) -> None:
        """A wildcard query reached a control key: discovery (no payload) or a request sent to
        no key in particular. Either way no answer: only the status key answers a wildcard."""
        try:
            if query.payload is None or not query.payload.to_bytes():
                log.debug("%s: discovery query on %s left to status", name, query.key_expr)
                return
            self._refused(
                name,
                f"a query on {query.key_expr} is not addressed to {key(self.robot, name)}; "
                "control acts only on a query on its exact key",
            )
        finally:
            query.drop()

    def _refused(self, name: str, error: str) -> None:
        """Every refused control request is logged and published, so an operator sees who
        tried what even when the asker does not report it."""
        log.warning("%s refused: %s", name, error)
        if self._telemetry is not None:
            self._telemetry.publish(
                "campaign/events",
                {
                    "kind": "refused",
                    "message": f"{name}: {error}",
                    "pose_index": None,
                    "stamp": time.time(),
                },
            )

    def status(self) -> dict[str, Any]:
        """``katanad.ServiceStatus``: the reply to ``katana/<robot>/status``."""
        assert self._hw is not None and self._telemetry is not None
        now = time.monotonic()
        arm = self._hw.arm
        nodes = []
        limit = 3 * arm.settings.heartbeat_ms / 1000.0
        for node, (age, state) in arm.heartbeats().items():
            nodes.append(
                {
                    "node": node,
                    "name": _node_name(node),
                    "nmt": None if state is None else _nmt_name(state),
                    "heartbeat_age_s": None if age is None else round(age, 3),
                    "alive": age is not None and age <= limit and state == 5,
                }
            )
        joints = self._telemetry.latest("state/joints")
        arm_state = None
        if joints is not None:
            at, payload = joints
            arm_state = dict(payload, age_s=round(now - at, 3))
            if self._running is None and self._state is not None:
                status = self._state.status
                arm_state["statusword"] = [int(w) for w in status]
                arm_state["quick_stop"] = not bool(np.any(status & Status.QUICK_STOP))
        model = arm.model
        ids = sorted(set(model.calibration_ids.values()))
        tracker = dict(self._tracker_state)
        at = tracker.pop("at", None)
        tracker["last_frame_age_s"] = None if at is None else round(now - at, 3)
        tracker.update(protocol=self.config["tracker"]["protocol"], at=self._tracker_name())
        return {
            "robot": self.robot,
            "software": {"name": "katanad", "version": __version__},
            "state": self._phase,
            "uptime_s": round(now - self._started, 3),
            "pid": os.getpid(),
            "bus": {
                "kind": self.config["bus"]["kind"],
                "at": self._bus_name(),
                "error": self._bus_error,
                "connected_nodes": [n["node"] for n in nodes if n["alive"]],
                "nodes": nodes,
            },
            "arm": arm_state,
            "tracker": tracker,
            "calibration": {
                "stamp": int(max(model.stamps.values())),
                "calibration_id": int(ids[0]) if len(ids) == 1 else None,
                "stamps": {str(n): int(s) for n, s in model.stamps.items()},
                "calibration_ids": {str(n): int(c) for n, c in model.calibration_ids.items()},
            },
            "campaign": self._campaign_state(),
            "control": {"enabled": self.config.control_enabled},
            "data_directory": str(self.config.data_directory),
        }

    def _campaign_state(self) -> dict[str, Any]:
        running = self._running
        if running is None:
            return {"running": False, "id": None, "last": self._last}
        progress = dict(running.progress)
        return {
            "running": True,
            "id": running.campaign.campaign_id,
            "directory": str(running.campaign.directory),
            "phase": progress.get("phase", "starting"),
            "pose": progress.get("pose", 0),
            "poses": progress.get("poses"),
            "aborting": running.aborted,
            "last": self._last,
        }

    def _start(self, query: zenoh.Query) -> dict[str, Any]:
        if self._running is not None:
            running = self._running.campaign.campaign_id
            return {
                "ok": False,
                "error": f"campaign {running} is running; one campaign at a time (abort it first)",
                "campaign_id": running,
                "exit_code": 1,
            }
        text = _payload_text(query)
        if not text.strip():
            raise InputError(
                "plan: none given; control/start takes a plan YAML naming this service's robot "
                f"(robot: {self.robot})"
            )
        plan, notes = self.admit(load_yaml(text, "plan"))
        directory = self._campaign_directory(plan)
        prepare_directory(directory)
        self._launch(plan, directory)
        log.info("campaign %s started over zenoh in %s", directory.name, directory)
        return {
            "ok": True,
            "campaign_id": directory.name,
            "directory": str(directory),
            "notes": notes,
        }

    def admit(self, doc: Any) -> tuple[Plan, list[str]]:
        """The plan a remote start may run here: validated as the CLI validates it, naming this
        robot, on this service's bus and tracker, reading and writing only under the data
        directory (real paths: a symlink there that leads out is refused)."""
        validate(doc, "plan")  # the CLI's checks and texts first
        if not isinstance(doc, dict) or "robot" not in doc:
            # The schema's default robot must not make an empty or partial request a start.
            raise InputError(
                f"plan: robot: missing; a plan started over Zenoh names its robot ({self.robot})"
            )
        given: dict[str, Any] = dict(doc)
        notes = []
        if given["robot"] != self.robot:
            raise InputError(
                f"plan: robot: {json.dumps(given['robot'])} is not this service's robot "
                f"{json.dumps(self.robot)}"
            )
        for section in ("bus", "tracker", "zenoh"):
            if section in given:
                notes.append(f"{section}: the service's own settings are used, the plan's ignored")
        given["bus"] = dict(self.config["bus"])
        given["tracker"] = dict(self.config["tracker"])
        given["zenoh"] = {"enabled": True}
        plan = validate(given, "plan")
        data = Path(os.path.realpath(self.config.data_directory))
        if plan.poses.generator == "list":
            plan = self._admit_poses_file(plan, data)
        output = _confined(data, plan["output"]["directory"])
        if output is None:
            raise InputError(
                f"plan: output.directory: {json.dumps(plan['output']['directory'])} leaves the "
                f"service's data directory {data}; campaigns are kept under it"
            )
        plan = dataclasses.replace(
            plan, output=dataclasses.replace(plan.output, directory=str(output))
        )
        notes.append(f"output.directory: {output}")
        return plan, notes

    def _admit_poses_file(self, plan: Plan, data: Path) -> Plan:
        """``poses.file``, confined like the output, and loaded now, so that a bad file is
        refused before anything moves. Its errors quote the file's cells: they are replaced by
        one that does not, since the reply goes to whoever asked."""
        given = plan["poses"]["file"]
        where = f"plan: poses.file: {json.dumps(given)}"
        real = _confined(data, given)
        if real is None:
            raise InputError(
                f"{where} is outside the service's data directory {data}; "
                "pose lists are read only from under it"
            )
        if not real.is_file():
            raise InputError(f"{where}: no such file under the service's data directory {data}")
        plan = dataclasses.replace(plan, poses=dataclasses.replace(plan.poses, file=str(real)))
        try:
            plan_poses(plan)
        except InputError:
            raise InputError(
                f"{where}: not a usable pose list (a CSV with columns q1..q5 in degrees within "
                "the joint limits); `katanad poses` on the service's machine says what is wrong"
            ) from None
        return plan

    def _campaign_directory(self, plan: Plan) -> Path:
        stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime())
        base = Path(plan["output"]["directory"])
        directory = base / f"{self.robot}-{stamp}"
        n = 2
        while directory.exists():
            directory = base / f"{self.robot}-{stamp}-{n}"
            n += 1
        return directory

    def _launch(self, plan: Plan, directory: Path) -> None:
        assert self._hw is not None and self._telemetry is not None
        hw, telemetry = self._hw, self._telemetry
        stop = threading.Event()

        def progress(payload: dict[str, Any]) -> None:
            if running.progress.get("phase") != payload["phase"]:
                self.notifier.status(f"campaign {campaign.campaign_id}: {payload['phase']}")
                log.info(
                    "campaign %s: %s (%s/%s poses)",
                    campaign.campaign_id,
                    payload["phase"],
                    payload["pose"],
                    payload["poses"],
                )
            running.progress = dict(payload)

        campaign = Campaign(
            plan,
            directory,
            telemetry=telemetry,
            stop=stop,
            echo=lambda line: log.info("campaign %s: %s", directory.name, line),
            progress=progress,
        )

        def work() -> None:
            before = hw.arm.settings
            motion = arm_settings(plan)
            hw.arm.settings = dataclasses.replace(
                before,
                velocity_deg_s=motion.velocity_deg_s,
                acceleration_deg_s2=motion.acceleration_deg_s2,
                move_timeout_s=motion.move_timeout_s,
            )
            try:
                running.outcome = campaign.run(hardware=hw)
            except REPORTED as exc:
                running.error = str(exc)
            except Exception as exc:
                log.exception("campaign %s crashed", campaign.campaign_id)
                running.error = f"internal error: {exc!r}"
            finally:
                hw.arm.settings = before
            if running.error is not None:  # ended before the runner could say so: say it here
                telemetry.publish(
                    "campaign/events",
                    {
                        "kind": "failed",
                        "message": running.error,
                        "pose_index": None,
                        "campaign_id": campaign.campaign_id,
                    },
                )
                telemetry.publish(
                    "campaign/progress",
                    {
                        "campaign_id": campaign.campaign_id,
                        "phase": "failed",
                        "pose": int(running.progress.get("pose", 0)),
                        "poses": int(running.progress.get("poses", 0)),
                        "elapsed_s": round(time.monotonic() - running.started, 3),
                        "eta_s": None,
                        "last_error": running.error,
                    },
                )

        thread = threading.Thread(target=work, name=f"campaign-{directory.name}", daemon=True)
        running = _Running(campaign, thread, time.monotonic())
        self._running = running
        self._phase = "campaign"
        self.notifier.status(f"campaign {campaign.campaign_id}: starting")
        thread.start()

    def _abort(self, query: zenoh.Query) -> dict[str, Any]:
        wanted = _abort_target(_payload_text(query))
        running = self._running
        if running is None:
            return {"ok": False, "error": "no campaign is running", "exit_code": 1}
        campaign_id = running.campaign.campaign_id
        if wanted not in ("all", campaign_id):
            return {
                "ok": False,
                "error": f"campaign {wanted} is not running (running: {campaign_id})",
                "campaign_id": campaign_id,
                "exit_code": 1,
            }
        running.aborted = True
        running.campaign.request_stop()
        log.info("campaign %s: abort requested over zenoh", campaign_id)
        self.notifier.status(f"campaign {campaign_id}: aborting")
        return {
            "ok": True,
            "campaign_id": campaign_id,
            "message": "the arm is quick-stopped and holds; the campaign ends resumable",
        }

    # -- the campaign's end ------------------------------------------------------------------

    def _reap(self, hw: Hardware) -> None:
        running = self._running
        if running is None or running.thread.is_alive():
            return
        self._running = None
        outcome = running.outcome
        if running.aborted:
            self._quick_stop(hw.arm)
        if not self._stopping:  # shutting down: nobody will ask any more
            with contextlib.suppress(BusError):
                hw.arm.model = hw.arm.read_model()  # the calibration stamp/id the arm now holds
        campaign_id = running.campaign.campaign_id
        self._last = {
            "id": campaign_id,
            "directory": str(running.campaign.directory),
            "status": "failed" if outcome is None else outcome.status,
            "aborted": running.aborted,
            "poses_measured": None if outcome is None else outcome.poses_measured,
            "poses_planned": None if outcome is None else outcome.poses_planned,
            "written": None if outcome is None else outcome.written,
            "message": running.error if outcome is None else outcome.message,
        }
        self._phase = "idle"
        log.info(
            "campaign %s ended: %s%s",
            campaign_id,
            self._last["status"],
            f" ({self._last['message']})" if self._last["message"] else "",
        )
        self.notifier.status(f"idle; campaign {campaign_id}: {self._last['status']}")

    def _quick_stop(self, arm: KatanaArm, latch: bool = False) -> None:
        try:
            arm.halt() if latch else arm.stop()
        except (BusError, OSError, RuntimeError) as exc:
            log.error("quick stop failed: %s", exc)
            return
        with contextlib.suppress(BusError):
            state = self._state = arm.read_positions()
            holding = not bool(np.any(state.status & Status.QUICK_STOP))
            log.info(
                "arm holding at %s deg (quick stop %s)",
                np.round(state.q_deg, 2).tolist(),
                "active" if holding else "not confirmed",
            )
            if self._telemetry is not None:
                self._telemetry.publish("state/joints", joint_payload(state))

    def _idle_status(self) -> str:
        tracker = self._tracker_state["state"]
        return f"idle: bus ok, tracker {tracker}, control {'on' if self.config.control_enabled else 'off'}"

    def _bus_name(self) -> str:
        bus = self.config["bus"]
        if bus["kind"] == "emulator":
            return "in-process arm emulator"
        return f"{bus['interface']} {bus['channel']} at {bus['bitrate']} bit/s"

    def _tracker_name(self) -> str:
        tracker = self.config["tracker"]
        if self.config["bus"]["kind"] == "emulator":
            return f"{tracker['protocol']}, in-process tracker emulator"
        return f"{tracker['protocol']} {tracker['host']}:{tracker['port']}"

    def _set_phase(self, phase: str) -> None:
        self._phase = phase
        self.notifier.status(phase)
        log.info("%s", phase)
