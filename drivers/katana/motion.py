"""The drives: the CiA 402 enable sequence, synchronous five-joint moves, homing, the quick stop
and the halt latch.

A halt may come from any thread (``halt()``) or a signal handler (``request_halt()``, flags
only). Every controlword that could set the arm in motion is sent under the link's round lock
after a last look at the halt flags, and ``halt()`` raises its flag before it takes that lock:
either the move's frames went first and the quick stop follows them, or the move is refused.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager, suppress

import can
import numpy as np
from canopen.profiles.p402 import State402
from numpy.typing import ArrayLike, NDArray

from ..arrays import FloatArray, IntArray
from ..errors import DriverInputError
from . import cia402 as od
from .cia402 import JOINT_NODES, Control, Status
from .encoding import COUNTS_PER_DEG
from .errors import (
    BusError,
    EnableError,
    FollowingError,
    HaltedError,
    LimitError,
    MoveTimeoutError,
    NotEnabledError,
    NotHomedError,
)
from .link import JointSample, NodeLink


def drive_state(statusword: int) -> str:
    """The CiA 402 state a statusword shows (``"OPERATION ENABLED"``, ``"FAULT"``, ...)."""
    for state, (mask, value) in State402.SW_MASK.items():
        if statusword & mask == value:
            return state
    return "UNKNOWN"


def check_limits(
    values: ArrayLike, limits: NDArray[np.float64] | NDArray[np.int64], unit: str, what: str
) -> FloatArray:
    """``values`` as a (5,) array if each is finite and inside its joint's [min, max] row of
    ``limits``; else the error names the first joint outside."""
    v = np.asarray(values, dtype=float)
    if v.shape != (len(JOINT_NODES),) or not np.all(np.isfinite(v)):
        raise DriverInputError(f"a target is {len(JOINT_NODES)} finite {what}, got {values!r}")
    outside = (v < limits[:, 0]) | (v > limits[:, 1])
    if np.any(outside):
        j = int(np.argmax(outside))
        raise LimitError(j + 1, float(v[j]), float(limits[j, 0]), float(limits[j, 1]), unit)
    return v


class Motion:
    """Everything that sets the drives' state or moves them, over one ``NodeLink``."""

    def __init__(self, link: NodeLink, soft_limits: IntArray) -> None:
        self._link = link
        self.soft_limits = soft_limits
        self._enabled = False
        self._halted = False
        # Set from any thread or a signal handler, read by the thread that drives the arm: a plain
        # attribute (one store is atomic under the GIL), no lock a signal handler could deadlock on.
        self._halt_requested = False

    # -- drive state -------------------------------------------------------------------------

    def _command(self, commands: tuple[Control, ...], expected: str, what: str) -> None:
        """Send ``commands`` to every joint's controlword, then confirm from its statusword that
        it reached ``expected`` (EnableError naming the joint if not)."""
        for joint in JOINT_NODES:
            sdo = self._link.nodes[joint].sdo
            with self._link.sdo_fault(joint, what):
                for command in commands:
                    sdo[od.CONTROLWORD].raw = command
                status = int(sdo[od.STATUSWORD].raw)
            if drive_state(status) != expected:
                raise EnableError(
                    joint,
                    f"{what}: {drive_state(status)} (statusword 0x{status:04X}), "
                    f"expected {expected}",
                )

    def enable(self) -> None:
        """The CiA 402 enable sequence on every joint, each confirmed OPERATION ENABLED."""
        if self.halted:
            raise HaltedError(None, "the arm was halted; recover() before enabling it")
        self._command(
            (Control.SHUTDOWN, Control.SWITCH_ON, Control.ENABLE_OPERATION),
            "OPERATION ENABLED",
            "enable",
        )
        self._enabled = True

    def disable(self) -> None:
        """Disable operation on every joint (SWITCHED ON: the power stage off, no motion)."""
        self._enabled = False  # first: a failure half-way still refuses every move
        self._command((Control.SWITCH_ON,), "SWITCHED ON", "disable")

    def recover(self) -> None:
        """Fault-reset and re-enable every joint (after a collision or EMCY has been dealt with),
        and lift the halt latch."""
        for joint in JOINT_NODES:
            with self._link.sdo_fault(joint, "fault reset"):
                self._link.nodes[joint].sdo[od.CONTROLWORD].raw = Control.FAULT_RESET
        self._link.clear_emergencies()
        self._halted = self._halt_requested = False
        self.enable()
        self._link.check()

    # -- halt --------------------------------------------------------------------------------

    def stop(self) -> None:
        """Quick-stop all joints: each brakes and holds (a later move re-enables them)."""
        self._link.send_control(Control.QUICK_STOP)

    def halt(self) -> None:
        """Quick-stop and latch: every later move is refused until ``recover()``, so a thread
        still running a campaign cannot lift the stop another thread asked for."""
        self._halt_requested = True
        self._halted = True
        self.stop()

    def request_halt(self) -> None:
        """Ask for a halt without touching the bus (see ``KatanaArm.request_halt``)."""
        self._halt_requested = True

    @property
    def halted(self) -> bool:
        return self._halted or self._halt_requested

    @contextmanager
    def _unless_halted(self) -> Iterator[None]:
        """Hold the round lock for frames that may set the arm moving, after a last look at the
        halt flags: a halt that came first refuses them."""
        with self._link.round_lock:
            self._check_halt()
            yield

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

    def _ready_to_move(self, what: str) -> None:
        if self.halted:
            raise HaltedError(None, f"the arm was halted; recover() before {what}")
        if not self._enabled:
            raise NotEnabledError(None, f"the drives are not enabled; enable() before {what}")
        self._link.check()

    # -- motion ------------------------------------------------------------------------------

    def move_to(
        self,
        target_counts: IntArray,
        velocity_deg_s: float | None = None,
        timeout_s: float | None = None,
        acceleration_deg_s2: float | None = None,
        on_sample: Callable[[JointSample], None] | None = None,
    ) -> JointSample:
        """Move all five joints to ``target_counts``; start together, arrive together.

        Each joint's velocity and acceleration are scaled by its share of the longest travel, so
        the five trapezoidal profiles have one shape and one duration. Velocity and acceleration
        not given are the settings'. ``on_sample`` is told each sample polled on the way (on
        this thread; whatever it raises halts the arm, as any fault does).
        """
        inside = check_limits(target_counts, self.soft_limits, "counts", "encoder counts")
        if not np.all(inside == np.rint(inside)):
            raise DriverInputError(f"a target is whole encoder counts, got {target_counts!r}")
        targets = inside.astype(np.int64)
        settings = self._link.settings
        speed = settings.velocity_deg_s if velocity_deg_s is None else velocity_deg_s
        if not speed > 0:
            raise DriverInputError(f"velocity must be > 0 deg/s, got {speed}")
        rate = settings.acceleration_deg_s2 if acceleration_deg_s2 is None else acceleration_deg_s2
        if not rate > 0:
            raise DriverInputError(f"acceleration must be > 0 deg/s^2, got {rate}")
        self._ready_to_move("moving again")
        self._require_homed()
        start = self._link.sample()
        cpd = np.abs(COUNTS_PER_DEG)
        travel = np.abs(targets - start.counts) / cpd  # joint degrees
        share = travel / travel.max() if travel.max() > 0 else np.ones(len(JOINT_NODES))
        velocity = speed * share
        accel = rate * share
        start_cw = Control.ENABLE_OPERATION | Control.NEW_SET_POINT | Control.CHANGE_IMMEDIATELY
        try:
            with self._unless_halted():
                for joint in JOINT_NODES:
                    # The profile goes in RPDOs 2 and 3 (synchronous): applied on the SYNC that
                    # starts the move, with no SDO round trips.
                    i = joint - 1
                    node = self._link.nodes[joint]
                    profile, deceleration = node.rpdo[2], node.rpdo[3]
                    profile["Profile velocity"].raw = max(1, round(velocity[i] * cpd[i]))
                    profile["Profile acceleration"].raw = max(1, round(accel[i] * cpd[i]))
                    deceleration["Profile deceleration"].raw = max(1, round(accel[i] * cpd[i]))
                    with self._link.transmit(f"profile RPDOs to joint {joint}"):
                        profile.transmit()
                        deceleration.transmit()
                self._link.send_control(start_cw, targets)
            with self._unless_halted():
                self._link.send_control(Control.ENABLE_OPERATION)  # set-point handshake: bit 4 to 0
        except BaseException as exc:  # the move may have started: hold, whatever went wrong
            self._halt_and_raise(exc)
        # Arrived means target reached *at this target*: a joint that missed its RPDO still
        # reports target reached at the old one.
        state = self._wait(lambda s: s.target_reached, timeout_s, "move", on_sample)
        off = np.abs(state.counts - targets) > settings.arrival_window_counts
        if np.any(off):
            j = int(np.argmax(off))
            self._halt_and_raise(
                BusError(
                    j + 1, f"stopped {int(state.counts[j] - targets[j])} counts from its target"
                )
            )
        return state

    def _wait(
        self,
        done: Callable[[JointSample], bool],
        timeout_s: float | None,
        what: str,
        on_sample: Callable[[JointSample], None] | None = None,
    ) -> JointSample:
        """Poll with SYNC until ``done``, telling ``on_sample`` each sample; any fault on the
        way halts the arm and is raised."""
        deadline = time.monotonic() + (timeout_s or self._link.settings.move_timeout_s)
        while True:
            self._check_halt()
            try:
                self._link.check()
                state = self._link.sample()
                if on_sample is not None:
                    on_sample(state)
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
            time.sleep(self._link.settings.poll_period_s)

    def _fault_of(self, joint: int, status: int, what: str) -> BusError:
        """The typed fault of a joint whose statusword shows one (its EMCY, when it came)."""
        try:
            self._link.check()
        except BusError as exc:
            return exc
        if status & Status.FOLLOWING_ERROR:
            kind = "homing error" if what == "homing" else "following error"
            return FollowingError(joint, f"{kind} (statusword 0x{status:04X})")
        return BusError(joint, f"drive fault during {what} (statusword 0x{status:04X})")

    # -- homing (mechanical-stop calibration) ------------------------------------------------

    def _require_homed(self) -> None:
        missing = self._link.unreferenced()
        if missing:
            raise NotHomedError(missing[0], "encoder not referenced; run the calibration (home)")

    def home(self, timeout_s: float | None = None) -> JointSample:
        """KNI's power-on calibration: each joint in turn drives to its mechanical stop, where its
        encoder is set to ``encoderOffset`` (CiA 402 homing mode, vendor method -1)."""
        self._ready_to_move("homing")
        for joint in JOINT_NODES:
            sdo = self._link.nodes[joint].sdo
            with self._link.sdo_fault(joint, "homing setup"):
                sdo[od.HOMING_METHOD].raw = od.HOMING_MECHANICAL_STOP
                sdo[od.MODE].raw = od.MODE_HOMING
                with self._unless_halted():
                    sdo[od.CONTROLWORD].raw = Control.ENABLE_OPERATION | Control.NEW_SET_POINT
            index = joint - 1

            def attained(state: JointSample, i: int = index) -> bool:
                return bool(state.status[i] & Status.SET_POINT_ACK)

            try:
                self._wait(attained, timeout_s, "homing")
            finally:  # a failed homing must not leave the drive in homing mode
                with self._link.sdo_fault(joint, "homing end"):
                    sdo[od.CONTROLWORD].raw = Control.ENABLE_OPERATION
                    sdo[od.MODE].raw = od.MODE_PROFILE_POSITION
        self._require_homed()
        return self._link.sample()
