"""The Katana 450 arm emulator: nodes 1-6 as canopen LocalNodes on a python-can virtual bus.

The nodes load the same EDS files as the driver and speak CiA 301/402 through the canopen stack
(SDO server, NMT slave with heartbeat, PDOs, EMCY producer). Behind them sits a physical arm with a
hidden truth (``Truth``): its real kinematic parameters, backlash and gravity deflection. The
daemon sees only encoder counts over CAN; ``true_tool_pose()`` is for the tracker emulator.

All CAN handling runs on the canopen notifier thread; motion is evaluated lazily from an emulated
clock (``speed`` times real time, 0 = instant), so there is no motion thread to stop.
"""

from __future__ import annotations

import json
import math
import struct
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any, ParamSpec, TypeVar

import can
import canopen
import numpy as np
from can.broadcastmanager import CyclicSendTaskABC
from can.interfaces.virtual import VirtualBus
from canopen.objectdictionary import ODVariable
from canopen.pdo import PdoMap
from canopen.sdo.exceptions import SdoAbortedError

from katanad.kinematics.forward import DEG, forward_kinematics, linearise
from katanad.kinematics.model import INDEX, NOMINAL, FloatArray

from ...protocols.katana450 import eds_for_node
from ..errors import DriverInputError
from ..katana import cia402 as co
from ..katana.cia402 import ALL_NODES, JOINT_NODES, Control, Status
from ..katana.encoding import (
    COUNTS_PER_DEG,
    ENCODER_OFFSET,
    SOFT_LIMITS_COUNTS,
    counts_to_model,
    link_records,
    model_to_counts_exact,
)
from .motion import Brake, Clock, Trapezoid, hold
from .truth import Truth

_P = ParamSpec("_P")
_R = TypeVar("_R")
_SYNC = 0x80
_NMT = 0x000
_RESET_COMMANDS = (0x81, 0x82)
_ABORT_REFUSED = 0x08000020  # "data cannot be transferred or stored"
_ABORT_VALUE_RANGE = 0x06090030  # "value range of parameter exceeded"
_GRAVITY = 9.80665
_HOLD_ERROR_COUNTS = 2.0  # a settled servo sits within this of its target
#: Registers persisted by a 0x1010 store: the arm's kinematic model.
_PERSISTED = [(co.LINK_PARAMETERS, s) for s in range(1, 6)] + [
    (co.CALIBRATION_STAMP, 0),
    (co.CALIBRATION_ID, 0),
]


@dataclass(frozen=True)
class MotionRecord:
    """The last move a joint started: when (emulated s), how long its profile takes, to where."""

    start: float
    duration: float
    target: int


class Faults:
    """Test-time fault injection; every switch is read on the notifier thread."""

    def __init__(self) -> None:
        self.silenced: set[int] = set()
        self.drops: dict[int, int] = {}
        self.delay_s = 0.0
        self.refused_writes: set[tuple[int, int]] = set()
        self.collisions: set[int] = set()

    def take_drop(self, cob_id: int) -> bool:
        left = self.drops.get(cob_id, 0)
        if left:
            self.drops[cob_id] = left - 1
        return left > 0


class _VirtualBus(VirtualBus):
    """The virtual bus, remembering its cyclic-send tasks (heartbeats) so that ``close()`` can
    join their threads instead of leaving them to die on their next wake-up."""

    def __init__(self, channel: str) -> None:
        super().__init__(channel=channel)
        self._cyclic: list[CyclicSendTaskABC] = []

    def _send_periodic_internal(
        self,
        msgs: can.Message | Sequence[can.Message],
        period: float,
        duration: float | None = None,
        autostart: bool = True,
        modifier_callback: Callable[[can.Message], None] | None = None,
    ) -> CyclicSendTaskABC:
        task = super()._send_periodic_internal(msgs, period, duration, autostart, modifier_callback)
        self._cyclic.append(task)
        return task

    def join_cyclic(self) -> None:
        for task in self._cyclic:
            task.stop()
            thread = getattr(task, "thread", None)
            if isinstance(thread, threading.Thread) and thread.is_alive():
                thread.join()


class _Network(canopen.Network):
    """The emulator's side of the bus, with the frame-level faults applied."""

    def __init__(self, bus: can.BusABC, faults: Faults) -> None:
        super().__init__(bus)
        self.NOTIFIER_CYCLE = 0.05
        self.faults = faults

    def send_message(self, can_id: int, data: bytes, remote: bool = False) -> None:
        if (can_id & 0x7F) in self.faults.silenced or self.faults.take_drop(can_id):
            return
        if self.faults.delay_s:
            time.sleep(self.faults.delay_s)
        super().send_message(can_id, data, remote)

    def notify(self, can_id: int, data: bytearray, timestamp: float) -> None:
        addressed = can_id & 0x7F if can_id & 0x780 in (0x200, 0x600) else None
        if addressed in self.faults.silenced:
            return
        super().notify(can_id, data, timestamp)


class NonVolatileMemory:
    """The nodes' stored registers: a JSON file under the state directory, or RAM only."""

    def __init__(self, state_dir: Path | None) -> None:
        self.path = None if state_dir is None else Path(state_dir) / "katana-nvm.json"
        self._data: dict[str, dict[str, float | int]] = {}
        if self.path is not None and self.path.exists():
            try:
                self._data = json.loads(self.path.read_text())
            except (OSError, ValueError) as exc:
                raise DriverInputError(
                    f"{self.path}: unreadable non-volatile memory: {exc}"
                ) from exc
            if not isinstance(self._data, dict):
                raise DriverInputError(f"{self.path}: non-volatile memory must be a JSON object")

    def load(self, node_id: int) -> dict[str, float | int]:
        return dict(self._data.get(str(node_id), {}))

    def save(self, node_id: int, values: Mapping[str, float | int]) -> None:
        self._data[str(node_id)] = dict(values)
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            tmp = self.path.with_suffix(".tmp")
            tmp.write_text(json.dumps(self._data, indent=1, sort_keys=True))
            tmp.replace(self.path)


def _key(index: int, sub: int) -> str:
    return f"0x{index:04X}:{sub}"


class _Registers:
    """Typed access to a LocalNode's stored object values, bypassing the SDO write callbacks."""

    def __init__(self, node: canopen.LocalNode) -> None:
        self.node = node

    def _var(self, index: int, sub: int) -> ODVariable:
        obj = self.node.object_dictionary[index]
        var = obj if isinstance(obj, ODVariable) else obj[sub]
        assert isinstance(var, ODVariable)
        return var

    def get(self, index: int, sub: int = 0) -> Any:
        var = self._var(index, sub)
        return var.decode_raw(self.node.get_data(index, sub))

    def put(self, index: int, sub: int, value: float | int) -> None:
        self.node.data_store.setdefault(index, {})[sub] = self._var(index, sub).encode_raw(value)


class _Drive:
    """One joint's CiA 402 drive: state machine, profile-position and homing motion, encoder."""

    def __init__(self, joint: int, regs: _Registers, emu: ArmEmulator, start_counts: float) -> None:
        self.joint = joint
        self.i = joint - 1
        self.regs = regs
        self.emu = emu
        self.state = "switch_on_disabled"
        self.controlword = 0
        self.segment: Trapezoid | Brake = hold(start_counts)
        self.t0 = emu.clock.now()
        self.target = round(start_counts)
        self.direction = 1.0  # sign of the last travel in model degrees (backlash side)
        self.referenced = False
        self.encoder_shift = -round(start_counts)  # unreferenced encoders read 0 at power-on
        self.blocked_at: float | None = None
        self.following_error = False
        self.internal_limit = False
        self.set_point_ack = False
        self.homing = False
        self.record = MotionRecord(self.t0, 0.0, self.target)

    # -- motion ----------------------------------------------------------------------------

    def physical(self) -> float:
        """The motor's true position (fractional counts in the referenced frame), now."""
        pos, _ = self._evaluate()
        return pos

    def _evaluate(self) -> tuple[float, float]:
        pos, vel = self.segment.at(self.emu.clock.since(self.t0))
        if self.blocked_at is not None and (pos - self.blocked_at) * self._travel_sign() > 0:
            window = self.regs.get(co.FOLLOWING_ERROR_WINDOW)
            blocked = self.blocked_at
            if abs(pos - blocked) > window and self.state != "fault":
                self._fault(co.EMCY_FOLLOWING_ERROR, blocked)
            return blocked, 0.0
        if self.homing and self.segment.duration <= self.emu.clock.since(self.t0):
            self._homing_done()
        return pos, vel

    def _travel_sign(self) -> float:
        seg = self.segment
        return math.copysign(1.0, seg.p1 - seg.p0) if isinstance(seg, Trapezoid) else 0.0

    def _start(self, target: float, velocity: float) -> None:
        now = self.emu.clock.now()
        here = self.physical()
        accel = float(self.regs.get(co.PROFILE_ACCELERATION))
        decel = float(self.regs.get(co.PROFILE_DECELERATION))
        self.segment = Trapezoid(here, target, max(velocity, 1.0), max(accel, 1.0), max(decel, 1.0))
        self.t0 = now
        self.record = MotionRecord(now, self.segment.duration, self.target)
        if target != here:
            self.direction = math.copysign(1.0, (target - here) / COUNTS_PER_DEG[self.i])
        self.blocked_at = None
        if self.joint in self.emu.faults.collisions:
            self.emu.faults.collisions.discard(self.joint)
            self.blocked_at = here + 0.5 * (target - here)

    def _stop(self, deceleration: float) -> None:
        pos, vel = self._evaluate()
        self.segment = Brake(pos, vel, max(deceleration, 1.0))
        self.t0 = self.emu.clock.now()
        self.homing = False

    def _fault(self, code: int, position: float) -> None:
        self.state = "fault"
        self.following_error = code == co.EMCY_FOLLOWING_ERROR
        self.segment = hold(position)
        self.t0 = self.emu.clock.now()
        self.blocked_at = None
        self.homing = False
        self.emu.nodes[self.joint].emcy.send(code, 0x80)

    def _new_set_point(self) -> None:
        """Controlword bit 4 rose in OPERATION ENABLED: start the move or the homing run."""
        self.set_point_ack = True
        if self.mode == co.MODE_HOMING:
            self.homing = True
            self.target = int(ENCODER_OFFSET[self.i])
            self._start(ENCODER_OFFSET[self.i], float(self.regs.get(co.PROFILE_VELOCITY)))
            return
        lower, upper = (self.regs.get(co.SOFTWARE_LIMITS, s) for s in (1, 2))
        raw = int(self.regs.get(co.TARGET_POSITION)) - self.encoder_shift
        target = min(max(raw, lower), upper)
        self.internal_limit = target != raw
        self.target = target
        residual = self.emu.rng.uniform(-_HOLD_ERROR_COUNTS, _HOLD_ERROR_COUNTS)
        self._start(target + residual, float(self.regs.get(co.PROFILE_VELOCITY)))

    def _homing_done(self) -> None:
        self.homing = False
        self.referenced = True
        self.encoder_shift = 0
        self.segment = hold(ENCODER_OFFSET[self.i])
        self.target = int(ENCODER_OFFSET[self.i])

    @property
    def mode(self) -> int:
        return int(self.regs.get(co.MODE))

    # -- CiA 402 -----------------------------------------------------------------------------

    def control(self, cw: int) -> None:
        """Apply a controlword (from an SDO write or a SYNC-applied RPDO)."""
        rising = cw & ~self.controlword
        self.controlword = cw
        if not cw & Control.NEW_SET_POINT:
            self.set_point_ack = False
        if self.state == "fault":
            if rising & Control.FAULT_RESET:
                self.state = "switch_on_disabled"
                self.following_error = False
            return
        was_enabled = self.state == "enabled"
        if not cw & 0x02:  # disable voltage
            self.state = "switch_on_disabled"
        elif not cw & 0x04:  # quick stop
            self.state = (
                "quick_stop" if self.state in ("enabled", "quick_stop") else "switch_on_disabled"
            )
        elif not cw & 0x01:  # shutdown
            self.state = "ready"
        elif not cw & 0x08:  # switch on (disable operation)
            self.state = "switched_on"
        elif self.state in ("ready", "switched_on", "quick_stop", "enabled"):
            self.state = "enabled"
        if was_enabled and self.state != "enabled":
            self._stop(float(self.regs.get(co.QUICK_STOP_DECELERATION)))
        elif self.state == "enabled" and rising & Control.NEW_SET_POINT:
            self._new_set_point()

    def statusword(self) -> int:
        pos, vel = self._evaluate()
        bits = {
            "switch_on_disabled": co.SWITCH_ON_DISABLED_STATE,
            "ready": co.READY_TO_SWITCH_ON_STATE,
            "switched_on": co.SWITCHED_ON_STATE,
            "enabled": co.OPERATION_ENABLED_STATE,
            "quick_stop": co.QUICK_STOP_ACTIVE_STATE,
            "fault": co.FAULT_STATE,
        }[self.state]
        status = bits | Status.VOLTAGE_ENABLED | Status.REMOTE
        settled = vel == 0.0 and self.emu.clock.since(self.t0) >= self.segment.duration
        if settled and abs(pos - self.target) <= self.regs.get(co.POSITION_WINDOW):
            status |= Status.TARGET_REACHED
        if self.internal_limit:
            status |= Status.INTERNAL_LIMIT
        homed = self.mode == co.MODE_HOMING and self.referenced and not self.homing
        if self.set_point_ack or homed:
            status |= Status.SET_POINT_ACK
        if self.following_error:
            status |= Status.FOLLOWING_ERROR
        return int(status)

    def encoder(self) -> int:
        """What the encoder reads: the physical position, quantised, in its current frame."""
        return round(self.physical()) + self.encoder_shift


class ArmEmulator:
    """Six CANopen nodes of an emulated Katana 450 on the python-can virtual bus ``channel``.

    ``speed`` scales emulated time (0: moves complete instantly). ``state_dir`` holds the arm's
    non-volatile memory (the stored link parameters); None keeps it in RAM for this instance.
    Close it (or use it as a context manager) to stop its threads.
    """

    def __init__(
        self,
        channel: str,
        truth: Truth | None = None,
        speed: float = 1.0,
        state_dir: Path | None = None,
        power_on_q_deg: FloatArray | None = None,
        seed: int = 0,
    ) -> None:
        self.truth = truth or Truth()
        self.clock = Clock(speed)
        self.faults = Faults()
        self.rng = np.random.default_rng(seed)
        self.memory = NonVolatileMemory(state_dir)
        self._lock = threading.RLock()
        self._bus = _VirtualBus(channel)
        self.network = _Network(self._bus, self.faults)
        self.nodes: dict[int, canopen.LocalNode] = {}
        self._regs: dict[int, _Registers] = {}
        self._pending: dict[int, tuple[int, int]] = {}
        self._pending_profile: dict[int, dict[int, int]] = {}
        for node_id in ALL_NODES:
            node = canopen.LocalNode(node_id, str(eds_for_node(node_id)))
            self.network.add_node(node)
            self.nodes[node_id] = node
            self._regs[node_id] = _Registers(node)
        start = model_to_counts_exact(
            self.truth.power_on_q_deg
            if power_on_q_deg is None
            else np.asarray(power_on_q_deg, dtype=float)
        )
        self.drives = {j: _Drive(j, self._regs[j], self, float(start[j - 1])) for j in JOINT_NODES}
        for node_id, node in self.nodes.items():
            self._power_on(node_id, node)
        self.network.subscribe(_SYNC, self._locked(self._on_sync))
        self.network.subscribe(_NMT, self._locked(self._on_nmt))
        self.network.connect()
        self._closed = False
        for node_id in ALL_NODES:
            self._boot(node_id)

    def _locked(self, fn: Callable[_P, _R]) -> Callable[_P, _R]:
        """``fn`` run under the emulator's lock (CAN callbacks and the true-pose query)."""

        def run(*args: _P.args, **kwargs: _P.kwargs) -> _R:
            with self._lock:
                return fn(*args, **kwargs)

        return run

    def _power_on(self, node_id: int, node: canopen.LocalNode) -> None:
        """Load factory values, then what the non-volatile memory holds; wire the callbacks."""
        regs = self._regs[node_id]
        regs.put(co.IDENTITY, 4, self.truth.serial + node_id)
        for sub, value in enumerate(link_records(NOMINAL)[node_id], start=1):
            regs.put(co.LINK_PARAMETERS, sub, value)
        for key, value in self.memory.load(node_id).items():
            index, subindex = key.split(":")
            regs.put(int(index, 16), int(subindex), value)
        if node_id in JOINT_NODES:
            for sub in (1, 2):
                regs.put(co.SOFTWARE_LIMITS, sub, int(SOFT_LIMITS_COUNTS[node_id - 1, sub - 1]))
            node.tpdo.read(from_od=True)  # type: ignore[no-untyped-call]
            node.rpdo.read(from_od=True)  # type: ignore[no-untyped-call]
            node.rpdo[1].add_callback(self._locked(partial(self._on_rpdo, node_id)))
            for number in (2, 3):  # the motion profile
                node.rpdo[number].add_callback(
                    self._locked(partial(self._on_profile_rpdo, node_id))
                )
        node.add_read_callback(self._locked(partial(self._on_read, node_id)))  # type: ignore[no-untyped-call]
        node.add_write_callback(self._locked(partial(self._on_write, node_id)))  # type: ignore[no-untyped-call]

    def _boot(self, node_id: int) -> None:
        """Boot-up message, then PRE-OPERATIONAL with the heartbeat running (CiA 301)."""
        node = self.nodes[node_id]
        node.data_store.pop(co.HEARTBEAT_TIME, None)  # communication parameters reset
        nmt = node.nmt
        nmt.state = "INITIALISING"
        nmt.state = "PRE-OPERATIONAL"

    # -- lifecycle ---------------------------------------------------------------------------

    def __enter__(self) -> ArmEmulator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Power off: stop heartbeats and the notifier, release the bus."""
        if self._closed:
            return
        self._closed = True
        for node in self.nodes.values():
            node.nmt.stop_heartbeat()  # type: ignore[no-untyped-call]
        self.network.disconnect()
        self._bus.join_cyclic()

    # -- CAN handlers (notifier thread, under the lock) --------------------------------------

    def _on_nmt(self, can_id: int, data: bytearray, timestamp: float) -> None:
        command, target = struct.unpack_from("BB", data)
        if command in _RESET_COMMANDS:
            for node_id in ALL_NODES:
                if target in (0, node_id) and node_id not in self.faults.silenced:
                    self._boot(node_id)

    def _on_rpdo(self, joint: int, pdo: PdoMap) -> None:
        """Synchronous RPDO (transmission type 1): buffered until the next SYNC."""
        if self.nodes[joint].nmt.state == "OPERATIONAL":
            self._pending[joint] = (int(pdo["Target position"].raw), int(pdo["Controlword"].raw))

    def _on_profile_rpdo(self, joint: int, pdo: PdoMap) -> None:
        """Synchronous profile RPDOs: buffered too, applied before that SYNC's set-point."""
        if self.nodes[joint].nmt.state == "OPERATIONAL":
            entries = self._pending_profile.setdefault(joint, {})
            entries.update({var.od.index: int(var.raw) for var in pdo.map})

    def _on_sync(self, can_id: int, data: bytearray, timestamp: float) -> None:
        """Apply the buffered RPDOs together, then send every joint's TPDO."""
        profiles, self._pending_profile = self._pending_profile, {}
        for joint, entries in profiles.items():
            for index, value in entries.items():
                self._regs[joint].put(index, 0, value)
        pending, self._pending = self._pending, {}
        for joint, (target, controlword) in pending.items():
            self._regs[joint].put(co.TARGET_POSITION, 0, target)
            self.drives[joint].control(controlword)
        for joint, drive in self.drives.items():
            node = self.nodes[joint]
            if joint in self.faults.silenced or node.nmt.state != "OPERATIONAL":
                continue
            tpdo = node.tpdo[1]
            tpdo["Position actual value"].raw = drive.encoder()
            tpdo["Statusword"].raw = drive.statusword()
            tpdo.transmit()

    def _on_read(self, node_id: int, index: int, subindex: int, od: ODVariable) -> int | None:
        """Live values of the drive; everything else comes from the node's stored registers."""
        drive = self.drives.get(node_id)
        if drive is None:
            return None
        live: dict[int, Callable[[], int]] = {
            co.STATUSWORD: drive.statusword,
            co.POSITION_ACTUAL: drive.encoder,
            co.MODE_DISPLAY: lambda: drive.mode,
            co.ENCODER_REFERENCED: lambda: int(drive.referenced),
            co.CONTROLWORD: lambda: drive.controlword,
        }
        return live[index]() if index in live else None

    def _on_write(
        self, node_id: int, index: int, subindex: int, od: ODVariable, data: bytes
    ) -> None:
        """SDO downloads with side effects (controlword, store), values the drive does not
        support (modes, homing methods), and the refused-write fault."""
        if (node_id, index) in self.faults.refused_writes:
            raise SdoAbortedError(_ABORT_REFUSED)
        value = od.decode_raw(data)
        supported = {
            co.MODE: (co.MODE_PROFILE_POSITION, co.MODE_HOMING),
            co.HOMING_METHOD: (co.HOMING_MECHANICAL_STOP,),
        }
        if value not in supported.get(index, (value,)):
            raise SdoAbortedError(_ABORT_VALUE_RANGE)
        if index == co.CONTROLWORD and node_id in self.drives:
            self.drives[node_id].control(int(value))
        elif index == co.STORE_PARAMETERS and subindex == 1:
            if value != co.SAVE_SIGNATURE:
                raise SdoAbortedError(_ABORT_REFUSED)
            regs = self._regs[node_id]
            self.memory.save(node_id, {_key(i, s): regs.get(i, s) for i, s in _PERSISTED})

    # -- fault injection (tests) -------------------------------------------------------------

    def silence(self, node_id: int) -> None:
        """The node stops dead: no heartbeat, no answers, no PDOs (until the emulator restarts)."""
        with self._lock:
            self.faults.silenced.add(node_id)
            self.nodes[node_id].nmt.stop_heartbeat()  # type: ignore[no-untyped-call]

    def drop_frames(self, cob_id: int, count: int = 1) -> None:
        """Lose the next ``count`` frames the emulator sends with ``cob_id``."""
        with self._lock:
            self.faults.drops[cob_id] = self.faults.drops.get(cob_id, 0) + count

    def delay_frames(self, seconds: float) -> None:
        """Delay every frame the emulator sends (heartbeats excepted) by ``seconds``."""
        self.faults.delay_s = seconds

    def force_following_error(self, joint: int) -> None:
        """The joint's next move is blocked halfway: a collision, reported as following error."""
        with self._lock:
            self.faults.collisions.add(joint)

    def refuse_sdo_write(self, node_id: int, index: int) -> None:
        """SDO downloads to ``index`` on the node abort (0x08000020)."""
        with self._lock:
            self.faults.refused_writes.add((node_id, index))

    def motion_record(self, joint: int) -> MotionRecord:
        """The last move the joint started (emulated time), for checking synchronised moves."""
        with self._lock:
            return self.drives[joint].record

    # -- the truth (never on the bus) --------------------------------------------------------

    def true_joint_angles(self) -> FloatArray:
        """The joints' real angles (model degrees): motor position with backlash and deflection."""
        with self._lock:
            counts = np.array([self.drives[j].physical() for j in JOINT_NODES])
            direction = np.array([self.drives[j].direction for j in JOINT_NODES])
        q = counts_to_model(counts)
        truth = self.truth
        if truth.backlash:
            q = q - 0.5 * truth.backlash_deg * direction
        if truth.deflection:
            jac = linearise(q[None, :], truth.params).jacobian[0]  # (3, 23), mm per unit
            thetas = [INDEX[f"theta{j}"] for j in JOINT_NODES]
            force = np.array([0.0, 0.0, -truth.tool_mass_kg * _GRAVITY])  # N, at the tool point
            torque_nm = force @ jac[:, thetas] / DEG / 1000.0  # N*mm/rad -> N*m
            q = q + truth.compliance_deg_per_nm * torque_nm
        return q

    def true_tool_pose(self) -> tuple[FloatArray, FloatArray]:
        """The tool's real pose in the robot's nominal base frame: position (3,) mm, rotation."""
        pose = forward_kinematics(self.true_joint_angles()[None, :], self.truth.params)
        return pose.position[0], pose.rotation[0]
