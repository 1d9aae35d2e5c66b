"""The Katana 450 motor-bus client: CANopen (CiA 301 + 402 profile position) on any python-can bus.

Synchronous by design: every call runs to completion (or raises) on the caller's thread. The only
threads are the ones python-can and canopen own (the bus notifier), and ``close()`` ends them.

Safety rules the code keeps:
- a target is checked against the software limits before any frame that could move the arm;
- all joints start on one SYNC and their profiles are scaled to arrive together;
- any fault seen while the arm moves (following error, EMCY, lost heartbeat, timeout) quick-stops
  every joint before the typed exception leaves, so the arm is left holding, never moving;
- a halt asked for from anywhere (``request_halt()``: a signal handler, another thread) is acted on
  by the thread driving the arm within one poll period (``poll_period_s``, 10 ms): it quick-stops
  every joint, raises ``HaltedError``, and every later move is refused until ``recover()``.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager, suppress
from dataclasses import dataclass, field
from functools import partial
from typing import Any

import can
import canopen
import numpy as np
from canopen.emcy import EmcyError
from canopen.pdo import PdoMap
from canopen.sdo.exceptions import SdoAbortedError, SdoCommunicationError
from numpy.typing import NDArray

from katanad.kinematics.model import JOINT_LIMITS, N_JOINTS, FloatArray

from ...protocols.katana450 import eds_for_node
from ..arrays import IntArray
from ..errors import DriverInputError
from . import cia402 as od
from .cia402 import ALL_NODES, JOINT_NODES, Control, Status
from .encoding import (
    COUNTS_PER_DEG,
    SOFT_LIMITS_COUNTS,
    counts_to_model,
    link_records,
    model_to_counts,
    params_from_records,
)
from .errors import (
    BootError,
    BusError,
    EmergencyError,
    FollowingError,
    HaltedError,
    Holds,
    LimitError,
    MoveTimeoutError,
    NodeLostError,
    NotHomedError,
    ParameterWriteError,
    WriteOutcome,
    nodes_text,
)

PRODUCT_CODE = 450
_NMT_RESET_COMMUNICATION = 0x82
_BOOT_UP = 0
_OPERATIONAL = 5
# OSError: a socketcand bus whose TCP link dies raises BrokenPipeError from send().
_SDO_ERRORS = (SdoAbortedError, SdoCommunicationError, can.CanError, OSError)
# python-can's socketcand client logs a traceback (ERROR) when its socket dies, canopen every SDO
# retry (WARNING). With no logging configured, Python's last-resort handler would print them on
# the user's terminal; the driver reports those faults itself, as typed errors. An application
# that configures logging still gets them: a NullHandler does not stop propagation.
for _library in ("can", "canopen"):
    logging.getLogger(_library).addHandler(logging.NullHandler())


@dataclass(frozen=True)
class BusConfig:
    """Where the bus is: any python-can interface; ``options`` go to ``can.Bus`` unchanged
    (``host``/``port`` for socketcand, ``fd`` for adapters that have it, ...)."""

    interface: str = "socketcan"
    channel: str = "can0"
    bitrate: int = 1_000_000
    options: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class ArmSettings:
    """Driver behaviour. Velocities are per joint, in model degrees."""

    heartbeat_ms: int = 100  # written to every node's 0x1017; 3 silent periods = node lost
    boot_timeout_s: float = 5.0
    sync_timeout_s: float = 0.25  # wait for all TPDOs after one SYNC
    poll_period_s: float = 0.01  # SYNC rate while the arm moves (100 Hz)
    velocity_deg_s: float = 40.0  # of the joint that moves furthest
    acceleration_deg_s2: float = 80.0
    following_error_deg: float = 2.0  # 0x6065 window: the collision threshold
    move_timeout_s: float = 60.0
    arrival_window_counts: int = 10  # a settled joint this close to its target has arrived


@dataclass(frozen=True)
class JointState:
    """All five joints sampled on one SYNC."""

    counts: IntArray  # (5,) encoder counts as the nodes report them
    q_deg: FloatArray  # (5,) the same as model joint angles
    status: NDArray[np.uint16]  # (5,) CiA 402 statuswords

    @property
    def target_reached(self) -> bool:
        return bool(np.all(self.status & Status.TARGET_REACHED))


#: One node's stored model: its five 0x2100 values, stamp (0x2101) and calibration id (0x2102).
_NodeModel = tuple[tuple[float, ...], int, int]


#: The stamp a node holds while its link record is being written (UNSIGNED32 max, the year 2106:
#: never a real one). Written first and replaced last, so a node cut off half-way says so.
WRITING_STAMP = 0xFFFFFFFF


@dataclass(frozen=True)
class StoredModel:
    """The kinematic model the arm holds: 23 parameters plus each node's calibration stamp/id."""

    params: FloatArray
    stamps: dict[int, int]
    calibration_ids: dict[int, int]

    def mixed(self) -> str | None:
        """None if all six nodes hold one set (one stamp, one calibration id); else what each
        holds. Every write gives all nodes the same stamp and id, so a difference means a write
        that did not complete."""
        groups: dict[tuple[int, int], list[int]] = {}
        for node, stamp in self.stamps.items():
            groups.setdefault((stamp, self.calibration_ids[node]), []).append(node)
        if len(groups) == 1 and WRITING_STAMP not in self.stamps.values():
            return None
        return ", ".join(
            f"{nodes_text(nodes)} stopped part-way through a write"
            if stamp == WRITING_STAMP
            else f"{nodes_text(nodes)} calibration id {cal} (stamp {stamp})"
            for (stamp, cal), nodes in groups.items()
        )


@dataclass
class _Sample:
    position: int
    status: int


class KatanaArm:
    """One connection to a Katana 450 motor bus. Connects, boots and enables on construction.

    Use as a context manager (or call ``close()``): that stops the bus threads.
    """

    def __init__(self, bus: BusConfig, settings: ArmSettings | None = None) -> None:
        self.settings = settings or ArmSettings()
        self._network = canopen.Network()
        self._network.NOTIFIER_CYCLE = 0.05  # so close() never waits long for the notifier
        self._lock = threading.Condition()
        self._heartbeat_at: dict[int, float] = {}
        self._nmt_state: dict[int, int] = {}
        self._booted: set[int] = set()
        self._referenced: set[int] = set()
        self._halted = False
        # Set from any thread or a signal handler, read by the thread that drives the arm: a plain
        # attribute (one store is atomic under the GIL), no lock a signal handler could deadlock on.
        self._halt_requested = False
        self._emcy: list[tuple[int, EmcyError]] = []
        self._samples: dict[int, _Sample] = {}
        self._closed = False
        self._nodes: dict[int, canopen.RemoteNode] = {}
        for node_id in ALL_NODES:
            node = canopen.RemoteNode(node_id, str(eds_for_node(node_id)))
            self._network.add_node(node)
            node.sdo.MAX_RETRIES = 3  # a lost frame costs one response timeout, not the call
            node.nmt.add_heartbeat_callback(partial(self._on_heartbeat, node_id))
            node.emcy.add_callback(partial(self._on_emcy, node_id))
            self._nodes[node_id] = node
        try:
            self._network.connect(
                interface=bus.interface, channel=bus.channel, bitrate=bus.bitrate, **bus.options
            )
        except (can.CanError, OSError, ValueError, TypeError) as exc:
            self._closed = True
            raise BootError(
                None, f"cannot open {bus.interface} channel {bus.channel}: {exc}"
            ) from exc
        assert self._network.notifier is not None  # connect() made it
        self._network.notifier.add_listener(_LinkWatch())
        try:
            self._boot()
            self.model = self.read_model()
        except BaseException:
            self.close()
            raise

    # -- lifecycle ---------------------------------------------------------------------------

    def __enter__(self) -> KatanaArm:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Disconnect and stop every bus thread. The arm keeps holding where it is."""
        if self._closed:
            return
        self._closed = True
        # The threads are stopped and the bus shut down before canopen re-raises what ended its
        # notifier (a link that died): that was reported when it happened.
        with suppress(can.CanError, OSError):
            self._network.disconnect()

    def _boot(self) -> None:
        """NMT reset-communication, wait for every boot-up, configure, enable, go operational."""
        self._network.nmt.send_command(_NMT_RESET_COMMUNICATION)
        deadline = time.monotonic() + self.settings.boot_timeout_s
        with self._lock:
            while not self._booted.issuperset(ALL_NODES):
                left = deadline - time.monotonic()
                if left <= 0:
                    missing = sorted(set(ALL_NODES) - self._booted)
                    raise BootError(
                        missing[0], f"no boot-up within {self.settings.boot_timeout_s} s"
                    )
                self._lock.wait(left)
        for node_id, node in self._nodes.items():
            with self._sdo_fault(node_id, "identity"):
                product = node.sdo[od.IDENTITY][2].raw
            if product != PRODUCT_CODE:
                raise BootError(node_id, f"product code {product}, expected {PRODUCT_CODE}")
            with self._sdo_fault(node_id, "heartbeat configuration"):
                node.sdo[od.HEARTBEAT_TIME].raw = self.settings.heartbeat_ms
        for joint in JOINT_NODES:
            node = self._nodes[joint]
            # The EDS defaults are the nodes' PDO mapping: no SDO round trips needed.
            node.tpdo.read(from_od=True)  # type: ignore[no-untyped-call]
            node.rpdo.read(from_od=True)  # type: ignore[no-untyped-call]
            node.tpdo[1].add_callback(partial(self._on_tpdo, joint))
            lower, upper = SOFT_LIMITS_COUNTS[joint - 1]
            window = abs(self.settings.following_error_deg * COUNTS_PER_DEG[joint - 1])
            with self._sdo_fault(joint, "drive configuration"):
                node.sdo[od.SOFTWARE_LIMITS][1].raw = int(lower)
                node.sdo[od.SOFTWARE_LIMITS][2].raw = int(upper)
                node.sdo[od.FOLLOWING_ERROR_WINDOW].raw = round(window)
                node.sdo[od.MODE].raw = od.MODE_PROFILE_POSITION
                for command in (Control.SHUTDOWN, Control.SWITCH_ON, Control.ENABLE_OPERATION):
                    node.sdo[od.CONTROLWORD].raw = command
        self._network.nmt.state = "OPERATIONAL"
        now = time.monotonic()
        with self._lock:
            self._heartbeat_at = dict.fromkeys(ALL_NODES, now)
            self._nmt_state = dict.fromkeys(ALL_NODES, _OPERATIONAL)

    # -- callbacks (notifier thread) ---------------------------------------------------------

    def _on_heartbeat(self, node_id: int, state: int) -> None:
        with self._lock:
            self._heartbeat_at[node_id] = time.monotonic()
            self._nmt_state[node_id] = state
            if state == _BOOT_UP:
                self._booted.add(node_id)
                self._referenced.discard(node_id)  # a node that rebooted may have lost it
            self._lock.notify_all()

    def _on_emcy(self, node_id: int, entry: EmcyError) -> None:
        if entry.code & 0xFF00 == 0:  # error reset: nothing to report
            return
        with self._lock:
            self._emcy.append((node_id, entry))
            self._lock.notify_all()

    def _on_tpdo(self, joint: int, pdo: PdoMap) -> None:
        sample = _Sample(int(pdo["Position actual value"].raw), int(pdo["Statusword"].raw))
        with self._lock:
            self._samples[joint] = sample
            self._lock.notify_all()

    # -- faults ------------------------------------------------------------------------------

    def check(self) -> None:
        """Raise the first pending fault: an EMCY, or a node silent for 3 heartbeat periods."""
        with self._lock:
            if self._emcy:
                node_id, entry = self._emcy.pop(0)
                if entry.code == od.EMCY_FOLLOWING_ERROR:
                    raise FollowingError(node_id, f"following error (EMCY 0x{entry.code:04X})")
                raise EmergencyError(node_id, entry.code, entry.get_desc())
            limit = 3 * self.settings.heartbeat_ms / 1000.0
            now = time.monotonic()
            for node_id in ALL_NODES:
                silent = now - self._heartbeat_at[node_id]
                if silent > limit:
                    raise NodeLostError(node_id, f"no heartbeat for {silent * 1000:.0f} ms")
                if self._nmt_state[node_id] != _OPERATIONAL:
                    raise NodeLostError(
                        node_id, f"left OPERATIONAL (NMT state {self._nmt_state[node_id]})"
                    )

    @contextmanager
    def _sdo_fault(self, node_id: int, what: str) -> Iterator[None]:
        """Turn SDO and bus errors into a BusError naming the node."""
        try:
            yield
        except _SDO_ERRORS as exc:
            raise BusError(node_id, f"{what}: {exc}") from exc

    # -- joint state -------------------------------------------------------------------------

    def _sync_round(self) -> dict[int, _Sample]:
        """One SYNC, and the TPDOs (position + statusword) that answer it within the timeout."""
        with self._lock:
            self._samples.clear()
        with self._transmit("SYNC"):
            self._network.sync.transmit()
        deadline = time.monotonic() + self.settings.sync_timeout_s
        with self._lock:
            while len(self._samples) < N_JOINTS and time.monotonic() < deadline:
                self._lock.wait(deadline - time.monotonic())
            return dict(self._samples)

    def _sample(self) -> JointState:
        """All five joints on one SYNC (three tries: a lost frame is not yet a fault)."""
        for _ in range(3):
            samples = self._sync_round()
            if len(samples) == N_JOINTS:
                counts = np.array([samples[j].position for j in JOINT_NODES], dtype=np.int64)
                status = np.array([samples[j].status for j in JOINT_NODES], dtype=np.uint16)
                return JointState(counts, counts_to_model(counts), status)
            missing = next(j for j in JOINT_NODES if j not in samples)
            self.check()  # a lost node explains the missing PDO better than a timeout
        raise BusError(missing, "no TPDO after 3 SYNCs")

    def heartbeats(self) -> dict[int, tuple[float | None, int | None]]:
        """Per node: seconds since its last heartbeat and its NMT state (None if never heard)."""
        now = time.monotonic()
        with self._lock:
            return {
                node: (
                    now - self._heartbeat_at[node] if node in self._heartbeat_at else None,
                    self._nmt_state.get(node),
                )
                for node in ALL_NODES
            }

    def read_positions(self) -> JointState:
        """All joint positions at once (one SYNC), as counts and as model angles."""
        self.check()
        return self._sample()

    # -- motion ------------------------------------------------------------------------------

    def _send_control(self, controlword: int, targets: IntArray | None = None) -> None:
        """RPDO to every joint, then SYNC: the joints apply it together, and their TPDOs
        answering that SYNC confirm it was applied."""
        for joint in JOINT_NODES:
            rpdo = self._nodes[joint].rpdo[1]
            if targets is not None:
                rpdo["Target position"].raw = int(targets[joint - 1])
            rpdo["Controlword"].raw = controlword
            with self._transmit(f"RPDO to joint {joint}"):
                rpdo.transmit()
        self._sync_round()

    @contextmanager
    def _transmit(self, what: str) -> Iterator[None]:
        """An adapter that refuses a frame (ENOBUFS, bus-off) is a bus fault, not a crash."""
        try:
            yield
        except (can.CanError, OSError) as exc:
            raise BusError(None, f"cannot send {what}: {exc}") from exc

    def stop(self) -> None:
        """Quick-stop all joints: each brakes and holds (a later move re-enables them)."""
        self._send_control(Control.QUICK_STOP)

    def halt(self) -> None:
        """Quick-stop and latch: every later move is refused until ``recover()``, so a thread
        still running a campaign cannot lift the stop another thread asked for."""
        self._halt_requested = True
        self._halted = True
        self.stop()

    def request_halt(self) -> None:
        """Ask for a halt without touching the bus: safe from a signal handler and from any
        thread. A move or homing in progress quick-stops within one poll period and raises
        ``HaltedError``; a move asked for later is refused; ``recover()`` lifts it."""
        self._halt_requested = True

    @property
    def halted(self) -> bool:
        """Whether a halt is latched (moves refused until ``recover()``)."""
        return self._halted or self._halt_requested

    def _check_halt(self) -> None:
        """Act on a requested halt: quick-stop every joint and raise ``HaltedError`` (if the bus
        itself has failed, the quick stop cannot reach the drives, and the next bus operation
        reports that fault)."""
        if self._halt_requested:
            self._halted = True
            self._halt_and_raise(HaltedError(None, "halted on request; the arm holds"))

    def _halt_and_raise(self, exc: BaseException) -> None:
        """Leave the arm holding, whatever else is wrong, then report ``exc``."""
        with suppress(BusError, can.CanError, OSError, RuntimeError):  # the bus may be the fault
            self.stop()
        raise exc

    def check_limits(self, q_deg: FloatArray) -> FloatArray:
        """``q_deg`` as a (5,) array if every joint is inside the software limits."""
        q = np.asarray(q_deg, dtype=float)
        if q.shape != (N_JOINTS,) or not np.all(np.isfinite(q)):
            raise DriverInputError(f"a target is {N_JOINTS} finite joint angles, got {q_deg!r}")
        outside = (q < JOINT_LIMITS[:, 0]) | (q > JOINT_LIMITS[:, 1])
        if np.any(outside):
            j = int(np.argmax(outside))
            raise LimitError(j + 1, float(q[j]), *map(float, JOINT_LIMITS[j]))
        return q

    def move_to(
        self,
        q_deg: FloatArray,
        velocity_deg_s: float | None = None,
        timeout_s: float | None = None,
    ) -> JointState:
        """Move all five joints to ``q_deg`` (model angles); start together, arrive together.

        Each joint's velocity and acceleration are scaled by its share of the longest travel, so
        the five trapezoidal profiles have one shape and one duration.
        """
        q = self.check_limits(q_deg)
        speed = self.settings.velocity_deg_s if velocity_deg_s is None else velocity_deg_s
        if not speed > 0:
            raise DriverInputError(f"velocity must be > 0 deg/s, got {speed}")
        if self.halted:
            raise HaltedError(None, "the arm was halted; recover() before moving again")
        self.check()
        self._require_homed()
        start = self._sample()
        travel = np.abs(q - start.q_deg)
        share = travel / travel.max() if travel.max() > 0 else np.ones(N_JOINTS)
        velocity = speed * share
        accel = self.settings.acceleration_deg_s2 * share
        cpd = np.abs(COUNTS_PER_DEG)
        for joint in JOINT_NODES:
            # The profile goes in RPDOs 2 and 3 (synchronous): applied on the SYNC that starts
            # the move, with no SDO round trips.
            i = joint - 1
            profile, deceleration = self._nodes[joint].rpdo[2], self._nodes[joint].rpdo[3]
            profile["Profile velocity"].raw = max(1, round(velocity[i] * cpd[i]))
            profile["Profile acceleration"].raw = max(1, round(accel[i] * cpd[i]))
            deceleration["Profile deceleration"].raw = max(1, round(accel[i] * cpd[i]))
            with self._transmit(f"profile RPDOs to joint {joint}"):
                profile.transmit()
                deceleration.transmit()
        start_cw = Control.ENABLE_OPERATION | Control.NEW_SET_POINT | Control.CHANGE_IMMEDIATELY
        targets = model_to_counts(q)
        window = self.settings.arrival_window_counts
        try:
            self._send_control(start_cw, targets)
            self._send_control(Control.ENABLE_OPERATION)  # set-point handshake: bit 4 back to 0
        except BaseException as exc:  # the move may have started: hold, whatever went wrong
            self._halt_and_raise(exc)
        # Arrived means target reached *at this target*: a joint that missed its RPDO still
        # reports target reached at the old one.
        state = self._wait(lambda s: s.target_reached, timeout_s, "move")
        off = np.abs(state.counts - targets) > window
        if np.any(off):
            j = int(np.argmax(off))
            self._halt_and_raise(
                BusError(
                    j + 1, f"stopped {int(state.counts[j] - targets[j])} counts from its target"
                )
            )
        return state

    def _wait(
        self, done: Callable[[JointState], bool], timeout_s: float | None, what: str
    ) -> JointState:
        """Poll with SYNC until ``done``; any fault on the way halts the arm and is raised."""
        deadline = time.monotonic() + (timeout_s or self.settings.move_timeout_s)
        while True:
            self._check_halt()
            try:
                self.check()
                state = self._sample()
            except BaseException as exc:  # Ctrl-C included: the arm is left holding
                self._halt_and_raise(exc)
            faulted = state.status & (Status.FAULT | Status.FOLLOWING_ERROR)
            if np.any(faulted):
                j = int(np.argmax(faulted != 0))
                self._halt_and_raise(self._fault_of(j + 1, int(state.status[j]), what))
            if done(state):
                return state
            self._check_halt()  # asked while this SYNC round ran: do not wait another period
            if time.monotonic() > deadline:
                self._halt_and_raise(MoveTimeoutError(None, f"{what} not finished in time"))
            time.sleep(self.settings.poll_period_s)

    def _fault_of(self, joint: int, status: int, what: str) -> BusError:
        """The typed fault of a joint whose statusword shows one (its EMCY, when it came)."""
        try:
            self.check()
        except BusError as exc:
            return exc
        if status & Status.FOLLOWING_ERROR:
            kind = "homing error" if what == "homing" else "following error"
            return FollowingError(joint, f"{kind} (statusword 0x{status:04X})")
        return BusError(joint, f"drive fault during {what} (statusword 0x{status:04X})")

    def recover(self) -> None:
        """Fault-reset and re-enable every joint (after a collision or EMCY has been dealt with)."""
        for joint in JOINT_NODES:
            with self._sdo_fault(joint, "fault reset"):
                sdo = self._nodes[joint].sdo
                for command in (
                    Control.FAULT_RESET,
                    Control.SHUTDOWN,
                    Control.SWITCH_ON,
                    Control.ENABLE_OPERATION,
                ):
                    sdo[od.CONTROLWORD].raw = command
        with self._lock:
            self._emcy.clear()
        self._halted = self._halt_requested = False
        self.check()

    # -- homing (mechanical-stop calibration) ------------------------------------------------

    def needs_homing(self) -> bool:
        """Whether any joint's encoder is unreferenced (after power-on, before calibration)."""
        return bool(self._unreferenced())

    def _unreferenced(self) -> list[int]:
        """Joints whose encoder is not referenced. A referenced encoder stays so until its node
        reboots (seen as a boot-up), so it is asked only once: five SDO round trips saved on
        every move."""
        out = []
        for joint in JOINT_NODES:
            with self._lock:
                if joint in self._referenced:
                    continue
            with self._sdo_fault(joint, "reference state"):
                referenced = bool(self._nodes[joint].sdo[od.ENCODER_REFERENCED].raw)
            with self._lock:
                if referenced:
                    self._referenced.add(joint)
                else:
                    out.append(joint)
        return out

    def _require_homed(self) -> None:
        missing = self._unreferenced()
        if missing:
            raise NotHomedError(missing[0], "encoder not referenced; run the calibration (home)")

    def home(self, timeout_s: float | None = None) -> JointState:
        """KNI's power-on calibration: each joint in turn drives to its mechanical stop, where its
        encoder is set to ``encoderOffset`` (CiA 402 homing mode, vendor method -1)."""
        if self.halted:
            raise HaltedError(None, "the arm was halted; recover() before homing")
        self.check()
        for joint in JOINT_NODES:
            sdo = self._nodes[joint].sdo
            with self._sdo_fault(joint, "homing setup"):
                sdo[od.HOMING_METHOD].raw = od.HOMING_MECHANICAL_STOP
                sdo[od.MODE].raw = od.MODE_HOMING
                sdo[od.CONTROLWORD].raw = Control.ENABLE_OPERATION | Control.NEW_SET_POINT
            index = joint - 1

            def attained(state: JointState, i: int = index) -> bool:
                return bool(state.status[i] & Status.SET_POINT_ACK)

            try:
                self._wait(attained, timeout_s, "homing")
            finally:  # a failed homing must not leave the drive in homing mode
                with self._sdo_fault(joint, "homing end"):
                    sdo[od.CONTROLWORD].raw = Control.ENABLE_OPERATION
                    sdo[od.MODE].raw = od.MODE_PROFILE_POSITION
        self._require_homed()
        return self._sample()

    # -- the stored model (0x2100-0x2102) ----------------------------------------------------

    def _read_node_model(self, node_id: int) -> _NodeModel:
        sdo = self._nodes[node_id].sdo
        with self._sdo_fault(node_id, "reading link parameters"):
            record = tuple(float(sdo[od.LINK_PARAMETERS][s].raw) for s in range(1, 6))
            return record, int(sdo[od.CALIBRATION_STAMP].raw), int(sdo[od.CALIBRATION_ID].raw)

    def read_model(self) -> StoredModel:
        """The kinematic model stored in the arm's nodes."""
        per_node = {n: self._read_node_model(n) for n in ALL_NODES}
        return StoredModel(
            params_from_records({n: v[0] for n, v in per_node.items()}),
            {n: v[1] for n, v in per_node.items()},
            {n: v[2] for n, v in per_node.items()},
        )

    def _write_node_model(
        self,
        node_id: int,
        record: tuple[float, ...],
        stamp: int,
        cal: int,
        current: _NodeModel | None = None,
    ) -> None:
        """Download one node's record, stamp and id, and verify them by reading back. With
        ``current`` (what the node holds), only what differs is sent. While the record is
        incomplete the stamp reads ``WRITING_STAMP``."""
        sdo = self._nodes[node_id].sdo
        changed = [
            (sub, value)
            for sub, value in enumerate(record, start=1)
            if current is None or current[0][sub - 1] != value
        ]
        with self._sdo_fault(node_id, "writing link parameters"):
            if changed:
                sdo[od.CALIBRATION_STAMP].raw = WRITING_STAMP
            for sub, value in changed:
                sdo[od.LINK_PARAMETERS][sub].raw = value
            if current is None or current[2] != cal:
                sdo[od.CALIBRATION_ID].raw = cal
            if changed or current is None or current[1] != stamp:
                sdo[od.CALIBRATION_STAMP].raw = stamp
        if self._read_node_model(node_id) != (record, stamp, cal):
            raise BusError(node_id, "read-back differs from what was written")

    def _store(self, node_id: int) -> None:
        with self._sdo_fault(node_id, "store (0x1010)"):
            self._nodes[node_id].sdo[od.STORE_PARAMETERS][1].raw = od.SAVE_SIGNATURE

    def write_model(
        self,
        params: FloatArray,
        calibration_id: int,
        stamp: int | None = None,
        should_stop: Callable[[], bool] | None = None,
    ) -> StoredModel:
        """Write, verify and store the 23 parameters in all six nodes: all or nothing.

        If anything goes wrong before the last node is stored (a node refuses, the bus fails,
        ``should_stop()`` turns true between two nodes, Ctrl-C, a bug), every node changed gets
        its previous values back (stored again if it had been) and ParameterWriteError says what
        the arm holds then, node by node. Values are stored as REAL32; the returned model is what
        the arm now holds.
        """
        records = link_records(np.asarray(params, dtype=float))
        stamp = int(time.time()) if stamp is None else stamp
        if stamp == WRITING_STAMP:
            raise ValueError(f"stamp 0x{WRITING_STAMP:X} is reserved: it marks a write under way")
        target = {n: (records[n], stamp, calibration_id) for n in ALL_NODES}
        in_use = dict.fromkeys(ALL_NODES, Holds.OLD)
        stored = dict.fromkeys(ALL_NODES, Holds.OLD)
        before: dict[int, _NodeModel] = {}
        try:
            for node_id in ALL_NODES:
                before[node_id] = self._read_node_model(node_id)
            for node_id in ALL_NODES:
                _stop_if(should_stop)
                in_use[node_id] = Holds.UNKNOWN
                self._write_node_model(node_id, *target[node_id], current=before[node_id])
                in_use[node_id] = Holds.NEW
            for node_id in ALL_NODES:
                _stop_if(should_stop)
                self._store_tracked(node_id, stored, Holds.NEW)
        except BaseException as exc:  # whatever it was, never leave a mixed set behind
            outcome = self._restore(before, target, in_use, stored, _lost_link(exc))
            if not isinstance(exc, Exception | KeyboardInterrupt):  # SystemExit and the like
                raise
            if isinstance(exc, BusError):
                node, detail = exc.node, exc.detail
            elif isinstance(exc, _Stopped | KeyboardInterrupt):
                node, detail = None, "interrupted"
            else:
                node, detail = None, f"failed: {exc!r}"
            raise ParameterWriteError(node, detail, outcome) from exc
        # Every node was read back equal to its target: no need to ask the bus again.
        self.model = StoredModel(
            params_from_records(records),
            dict.fromkeys(ALL_NODES, stamp),
            dict.fromkeys(ALL_NODES, calibration_id),
        )
        return self.model

    def _store_tracked(self, node_id: int, stored: dict[int, Holds], result: Holds) -> None:
        """Store the node; ``stored[node_id]`` becomes ``result`` once it confirms, stays as it
        was if it refuses (an SDO abort: nothing stored), and is unknown if the bus fails before
        its answer (the store may or may not have happened)."""
        was, stored[node_id] = stored[node_id], Holds.UNKNOWN
        try:
            self._store(node_id)
        except BusError as exc:
            if isinstance(exc.__cause__, SdoAbortedError):
                stored[node_id] = was
            raise
        stored[node_id] = result

    def _restore(
        self,
        before: Mapping[int, _NodeModel],
        target: Mapping[int, _NodeModel],
        in_use: dict[int, Holds],
        stored: dict[int, Holds],
        lost: bool,
    ) -> WriteOutcome:
        """Put ``before`` back into every node the write changed (or may have), store it again
        where a store was tried, and account for each node as it goes: ``in_use``/``stored`` end
        as what is known of the node afterwards. Stops at the first sign that the bus itself is
        gone (every further node would only cost its timeouts)."""
        rolled_back = []
        for node_id in ALL_NODES:
            if in_use[node_id] is Holds.OLD and stored[node_id] is Holds.OLD:
                continue  # not touched
            try:
                current = self._read_node_model(node_id)
                lost = False
                if current != before[node_id]:  # else it refused, or was never reached
                    in_use[node_id] = Holds.UNKNOWN
                    self._write_node_model(node_id, *before[node_id], current=current)
                    rolled_back.append(node_id)
                in_use[node_id] = Holds.OLD
                if stored[node_id] is not Holds.OLD:
                    self._store_tracked(node_id, stored, Holds.OLD)
            except BusError as exc:
                lost = _lost_link(exc)
                if lost:
                    break
                # The node refused its rollback but the bus works: ask it what it holds now.
                in_use[node_id] = self._holds(node_id, before[node_id], target[node_id])
        return WriteOutcome(dict(in_use), dict(stored), lost, tuple(rolled_back))

    def _holds(self, node_id: int, old: _NodeModel, new: _NodeModel) -> Holds:
        try:
            current = self._read_node_model(node_id)
        except BusError:
            return Holds.UNKNOWN
        return Holds.OLD if current == old else Holds.NEW if current == new else Holds.UNKNOWN


class _Stopped(Exception):  # noqa: N818 - a request, not an error
    """``should_stop()`` asked a model write to stop."""


def _stop_if(should_stop: Callable[[], bool] | None) -> None:
    if should_stop is not None and should_stop():
        raise _Stopped


def _lost_link(exc: BaseException) -> bool:
    """Whether ``exc`` comes from the link to the bus failing (a socket error, python-can's
    CanError), not from a node refusing or not answering."""
    seen: BaseException | None = exc
    while seen is not None:
        if isinstance(seen, OSError | can.CanError):
            return True
        seen = seen.__cause__  # raise ... from: the driver's own wrapping, never a bystander
    return False


class _LinkWatch(can.Listener):
    """Takes python-can's notifier errors (a socketcand link that died), so the notifier thread
    does not end with a traceback on the terminal. The error stays recorded in the notifier:
    canopen raises it from the next send, which the driver turns into a BusError."""

    def on_message_received(self, msg: can.Message) -> None:
        pass

    def on_error(self, exc: Exception) -> None:
        pass
