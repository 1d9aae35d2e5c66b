"""A Katana 4xx arm through its controller's KNI protocol, in the arm's own terms: encoder counts.

Safety invariants, enforced here (as the CANopen driver enforces its own):

- **Any fault during a move or homing leaves the arm holding.** Every joint is frozen where it
  stands (``C`` m 8 at its position, motor by motor, as KNI's ``freezeRobot``) before the fault
  is raised: a collision, a timeout, a halt, even Ctrl-C in the poll loop's sleep. A lost link
  can carry no freeze; the controller is left with its last target.
- **A halt is latched.** ``halt()`` (any thread) and ``request_halt()`` (flags only: a signal
  handler) freeze the arm; every later move is refused until ``recover()``. Every command that
  can set the arm in motion is sent after a last look at the halt flags, under the link's lock,
  and ``halt()`` raises its flag before it queues its freeze behind that lock.
- **Nothing moves before it is asked to.** Opening sends no target; ``enable()`` only allows
  moves; nothing is ever switched off (``C`` flag 0 lets a real arm's motors go limp, and its
  links drop under their weight): ``recover()`` re-arms a crashed motor with a freeze.
- **Targets inside the encoder range only**, checked before anything is sent.

KNI has no SYNC: the six positions come from one ``N`` 3 read, the six statuses from the next.
The controller needs about 40 ms a command, so moves are polled at ``poll_period_s`` (default
40 ms) and homing at ``homing_poll_s`` (default 1 s, as KNI polls it).
"""

from __future__ import annotations

import contextlib
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import NoReturn

import numpy as np
from numpy.typing import NDArray

from ..arrays import FloatArray, IntArray
from ..errors import ArmCollisionError, ArmHaltedError, DriverInputError
from . import protocol
from .errors import KniError, KniProtocolError
from .link import KniLink
from .protocol import (
    ACCELERATION,
    ACCELERATIONS,
    ALL_MOTORS,
    CALIBRATE_ALL,
    MAX_MASTER_VERSION,
    MAX_SPEED,
    SPEED_LIMITS,
    Flag,
    MotorStatus,
)

MOTORS = (1, 2, 3, 4, 5, 6)  # slave ids; 6 is the gripper
JOINTS = (1, 2, 3, 4, 5)


_STATUSES = frozenset(int(s) for s in MotorStatus)


def _motor(motor: int) -> str:
    return "gripper (motor 6)" if motor == 6 else f"joint {motor} (motor {motor})"


class KniMotorError(KniError):
    """A fault of one motor (or the controller, motor None), named."""

    def __init__(self, motor: int | None, message: str) -> None:
        super().__init__(f"{'controller' if motor is None else _motor(motor)}: {message}")
        self.node = motor


class KniBootError(KniMotorError):
    """The controller did not answer start-up as a Katana 4xx does."""


class KniCollisionError(KniMotorError, ArmCollisionError):
    """A motor was blocked on its way (status 40): a collision."""


class KniTimeoutError(KniMotorError):
    """A move or the calibration did not finish in time."""


class KniNotHomedError(KniMotorError):
    """A motor's position is not referenced: run the calibration (``home()``) first."""


class KniNotEnabledError(KniMotorError):
    """A move asked of an arm that was not enabled."""


class KniHaltedError(KniMotorError, ArmHaltedError):
    """The arm was halted: it holds, every move is refused until ``recover()``."""


class KniLimitError(DriverInputError):
    """A target outside a motor's encoder range; refused before anything was sent."""


@dataclass(frozen=True)
class KniSettings:
    """How the driver works the controller. Speeds and accelerations in joint degrees."""

    velocity_deg_s: float = 40.0  # of the joint that moves furthest
    acceleration_deg_s2: float = 80.0
    move_timeout_s: float = 60.0
    homing_timeout_s: float = 120.0
    poll_period_s: float = 0.04
    homing_poll_s: float = 1.0
    arrival_window_counts: int = 10


@dataclass(frozen=True)
class KniSample:
    """The five joints' positions (one ``N`` 3 read) and statuses (the next ``N`` 1 read)."""

    counts: IntArray  # (5,)
    status: NDArray[np.uint16]  # (5,)

    def all(self, status: MotorStatus) -> bool:
        return bool(np.all(self.status == status))


class KniController:
    """One Katana 4xx controller over ``link``. ``soft_limits`` (5, 2) are each joint's encoder
    range in counts (rows joints, columns min, max); ``counts_per_deg`` (5,) the signed encoder
    counts per joint degree, both from the arm's KNI configuration."""

    def __init__(
        self,
        link: KniLink,
        soft_limits: IntArray,
        counts_per_deg: FloatArray,
        settings: KniSettings | None = None,
    ) -> None:
        self.link = link
        self.soft_limits = np.asarray(soft_limits, dtype=np.int64)
        self.counts_per_deg = np.asarray(counts_per_deg, dtype=float)
        self.settings = settings or KniSettings()
        self.master_version: tuple[int, int] | None = None
        self._enabled = False
        self._halted = False
        # Set from any thread or a signal handler: a plain attribute, no lock to deadlock on.
        self._halt_requested = False
        self._halt_count = 0  # halts asked for so far: recover() lifts only the earlier ones
        self._profile: dict[int, tuple[int, int]] = {}  # per joint the (speed, acceleration) sent

    # -- life cycle --------------------------------------------------------------------------

    def open(self) -> None:
        """Connect and start up as KNI does with a 4xx configuration: every motor's version,
        clear the move buffers, the master's version; then collision detection on. Moves
        nothing."""
        self.link.open()
        try:
            for motor in MOTORS:
                reply = self._command(b"V" + bytes([motor, 32]), motor, "version")
                if reply[1] == 0:  # KNI's own test of a motor's answer
                    raise KniBootError(motor, "did not answer the version request")
            self._command(b"C" + bytes([ALL_MOTORS, Flag.CLEAR_BUFFERS]) + protocol.s16(0), None)
            version = self._command(b"B", None, "master version")
            self.master_version = (version[1], version[2])
            if version[1] > MAX_MASTER_VERSION:
                raise KniBootError(
                    None,
                    f"master firmware {version[1]}.{version[2]} is not a Katana 4xx's "
                    f"(at most version {MAX_MASTER_VERSION})",
                )
            self._command(b"A" + bytes([0, 1]), None, "collision detection on")
        except BaseException:
            self.link.close()
            raise
        self._profile.clear()

    def close(self) -> None:
        self.link.close()

    def enable(self) -> None:
        """Allow moves. The controller switches a motor on with its first target; a motor that
        is crashed must be recovered first."""
        sample = self.read_positions()
        crashed = np.flatnonzero(sample.status == MotorStatus.CRASHED)
        if crashed.size:
            raise KniCollisionError(int(crashed[0]) + 1, "crashed (status 40); recover() first")
        self._enabled = True

    def disable(self) -> None:
        """Refuse moves from now on; every motor holds where it is (frozen, still powered)."""
        self._enabled = False
        self.stop()

    # -- state -------------------------------------------------------------------------------

    def check(self) -> None:
        """Raise if the link has been lost (KNI has no heartbeat: faults come with replies)."""
        if self.link.lost is not None:
            raise KniMotorError(None, f"link lost: {self.link.lost}")

    def read_positions(self) -> KniSample:
        positions = self._command(b"N" + bytes([3, 0]), None, "positions")
        statuses = self._command(b"N" + bytes([1, 0]), None, "statuses")
        counts = np.array(struct.unpack_from(">5h", positions, 1), dtype=np.int64)
        status = np.frombuffer(statuses, dtype=np.uint8, count=5, offset=1).astype(np.uint16)
        unknown = [int(b) for b in status if int(b) not in _STATUSES]
        if unknown:  # not a status reply: the link is out of step; never use such a sample
            raise KniProtocolError(f"reply to N 1: {unknown[0]} is no motor status")
        return KniSample(counts, status)

    def needs_homing(self) -> bool:
        return bool(np.any(self.read_positions().status == MotorStatus.NOT_VALID))

    def last_heard(self) -> float | None:
        """Seconds since the controller last answered (None: never)."""
        heard = self.link.last_reply
        return None if heard is None else time.monotonic() - heard

    # -- motion ------------------------------------------------------------------------------

    def check_limits(self, targets: IntArray) -> IntArray:
        t = np.asarray(targets)
        if t.shape != (len(JOINTS),) or not np.all(np.isfinite(t)) or not np.all(t == np.rint(t)):
            raise DriverInputError(f"a target is {len(JOINTS)} whole encoder counts, got {t!r}")
        outside = (t < self.soft_limits[:, 0]) | (t > self.soft_limits[:, 1])
        if np.any(outside):
            j = int(np.argmax(outside))
            low, high = self.soft_limits[j]
            raise KniLimitError(
                f"{_motor(j + 1)}: target {int(t[j])} counts is outside its encoder range "
                f"[{low}, {high}]"
            )
        return t.astype(np.int64)

    def home(self, timeout_s: float | None = None) -> KniSample:
        """The 4xx calibration: the firmware drives every motor to its mechanical stop (order
        and direction per the configuration) and leaves it at its ``encoderPositionAfter``."""
        self._ready_to_move("calibrating")
        try:
            calibrate = b"C" + bytes([ALL_MOTORS, Flag.CALIBRATE]) + protocol.s16(CALIBRATE_ALL)
            self._command(calibrate, None, "calibration", moves=True)
        except BaseException as exc:
            self._freeze_and_raise(exc)
        sample = self._wait(
            lambda s: not np.any(s.status == MotorStatus.CALIBRATING),
            timeout_s or self.settings.homing_timeout_s,
            "calibration",
            self.settings.homing_poll_s,
        )
        unreferenced = np.flatnonzero(sample.status == MotorStatus.NOT_VALID)
        if unreferenced.size:
            raise KniNotHomedError(
                int(unreferenced[0]) + 1, "still not referenced after calibration"
            )
        self._profile.clear()  # the calibration ran with the firmware's own speeds
        return sample

    def move_to(
        self,
        targets: IntArray,
        velocity_deg_s: float | None = None,
        timeout_s: float | None = None,
        acceleration_deg_s2: float | None = None,
        on_sample: Callable[[KniSample], None] | None = None,
    ) -> KniSample:
        """Move the five joints to ``targets`` (counts). Each joint's speed limit is scaled by
        its share of the longest travel, so all arrive together (to the controller's whole
        counts per 10 ms); the acceleration is the controller's nearest step (1 or 2).
        ``on_sample`` is told each sample polled on the way; whatever it raises freezes the
        arm, as any fault does."""
        t = self.check_limits(targets)
        speed = self.settings.velocity_deg_s if velocity_deg_s is None else velocity_deg_s
        rate = (
            self.settings.acceleration_deg_s2
            if acceleration_deg_s2 is None
            else acceleration_deg_s2
        )
        if not speed > 0 or not rate > 0:
            raise DriverInputError(
                f"velocity and acceleration must be > 0, got {speed} deg/s, {rate} deg/s^2"
            )
        self._ready_to_move("moving again")
        start = self.read_positions()
        not_valid = np.flatnonzero(start.status == MotorStatus.NOT_VALID)
        if not_valid.size:
            raise KniNotHomedError(int(not_valid[0]) + 1, "not referenced; run the calibration")
        cpd = np.abs(self.counts_per_deg)
        travel = np.abs(t - start.counts) / cpd
        share = travel / travel.max() if travel.max() > 0 else np.ones(len(JOINTS))
        # counts per 10 ms, and counts per 10 ms per 10 ms
        wanted = speed * share * cpd / 100.0
        # Above the controller's one-byte limit, every joint slows by the same factor: they
        # still arrive together.
        wanted *= min(1.0, MAX_SPEED / float(wanted.max()))
        speeds = np.clip(np.ceil(wanted), 1, MAX_SPEED).astype(int)
        accels = np.clip(np.rint(rate * cpd / 10_000.0), *ACCELERATIONS).astype(int)
        try:
            for joint in JOINTS:
                self._set_profile(joint, int(speeds[joint - 1]), int(accels[joint - 1]))
            for joint in JOINTS:
                target = protocol.s16(int(t[joint - 1]))
                self._command(b"C" + bytes([joint, Flag.TARGET]) + target, joint, "target", True)
        except BaseException as exc:  # the move may have started: hold, whatever went wrong
            self._freeze_and_raise(exc)

        def arrived(sample: KniSample) -> bool:
            near = np.abs(sample.counts - t) <= self.settings.arrival_window_counts
            return sample.all(MotorStatus.HOLDING) and bool(np.all(near))

        return self._wait(
            arrived, timeout_s or self.settings.move_timeout_s, "move", on_sample=on_sample
        )

    def _set_profile(self, joint: int, speed: int, acceleration: int) -> None:
        """Send a joint's speed limits and acceleration if they differ from what it has."""
        if self._profile.get(joint) == (speed, acceleration):
            return
        self._command(b"S" + bytes([joint, SPEED_LIMITS, speed, speed, 0]), joint, "speed")
        self._command(b"S" + bytes([joint, ACCELERATION, acceleration, 0, 0]), joint, "accel")
        self._profile[joint] = (speed, acceleration)

    def _wait(
        self,
        done: Callable[[KniSample], bool],
        timeout_s: float,
        what: str,
        period: float = 0.0,
        on_sample: Callable[[KniSample], None] | None = None,
    ) -> KniSample:
        """Poll until ``done``, telling ``on_sample`` each sample; a crash, the deadline, a
        halt or any error (Ctrl-C in a sleep included) freezes the arm before it is raised."""
        deadline = time.monotonic() + timeout_s
        period = period or self.settings.poll_period_s
        while True:
            try:
                self._check_halt()
                sample = self.read_positions()
                if on_sample is not None:
                    on_sample(sample)
                crashed = np.flatnonzero(sample.status == MotorStatus.CRASHED)
                if crashed.size:
                    raise KniCollisionError(
                        int(crashed[0]) + 1, f"blocked during the {what} (status 40)"
                    )
                if done(sample):
                    return sample
                if time.monotonic() > deadline:
                    moving = np.flatnonzero(sample.status != MotorStatus.HOLDING)
                    motor = int(moving[0]) + 1 if moving.size else None
                    raise KniTimeoutError(motor, f"{what} not finished in {timeout_s:g} s")
                self._sleep_watching_halt(period)
            except BaseException as exc:
                self._freeze_and_raise(exc)

    def _sleep_watching_halt(self, period: float) -> None:
        """Sleep ``period``, in steps short enough to act on a halt request in time."""
        end = time.monotonic() + period
        while (left := end - time.monotonic()) > 0:
            self._check_halt()
            time.sleep(min(left, 0.02))

    # -- stopping ----------------------------------------------------------------------------

    def stop(self) -> None:
        """Freeze every joint where it stands, one by one at its current position, as KNI's
        ``freezeRobot`` does (the position goes with the freeze: never a made-up one); the next
        move goes on from there."""
        positions = self._command(b"N" + bytes([3, 0]), None, "positions")
        for joint in JOINTS:
            here = positions[1 + 2 * (joint - 1) : 3 + 2 * (joint - 1)]
            self._command(b"C" + bytes([joint, Flag.FREEZE]) + here, joint, "freeze")

    def halt(self) -> None:
        """Freeze and latch, from any thread: later moves are refused until ``recover()``."""
        self._halt_count += 1
        self._halt_requested = True
        self._halted = True
        self.stop()

    def request_halt(self) -> None:
        self._halt_count += 1
        self._halt_requested = True

    @property
    def halted(self) -> bool:
        return self._halted or self._halt_requested

    def recover(self) -> None:
        """Re-arm crashed motors (a freeze where they stand, as KNI's ``unBlock`` does: never
        switched off, which would let the arm drop), lift the halt latch and allow moves again.
        A halt that comes while this runs stays latched."""
        count = self._halt_count
        sample = self.read_positions()
        for i in np.flatnonzero(sample.status == MotorStatus.CRASHED):
            joint = int(i) + 1
            here = protocol.s16(int(sample.counts[i]))
            self._command(b"C" + bytes([joint, Flag.FREEZE]) + here, joint, "re-arm after a crash")
        if self._halt_count == count:
            self._halted = False
            self._halt_requested = False
        self._enabled = True

    # -- internals ---------------------------------------------------------------------------

    def _command(
        self, packet: bytes, motor: int | None, what: str = "", moves: bool = False
    ) -> bytes:
        """One command; a C reply whose second byte is 0 is the controller refusing it. A
        command that ``moves`` the arm is sent only after a last look at the halt flags under
        the link's lock, so a halt (flag first, then its freeze behind that lock) either
        refuses it or follows it."""
        reply = self.link.command(packet, self._refuse_if_halted if moves else None)
        if packet[:1] == b"C" and reply[1] == 0:  # KNI's own test: byte 1 non-zero
            raise KniMotorError(motor, f"the controller did not accept {what or 'the command'}")
        return reply

    def _ready_to_move(self, what: str) -> None:
        self._check_halt()
        if not self._enabled:
            raise KniNotEnabledError(None, f"not enabled; enable() before {what}")

    def _check_halt(self) -> None:
        if self._halt_requested and not self._halted:
            self._halted = True
            self.stop()
        if self._halted:
            raise KniHaltedError(None, "halted; recover() before moving again")

    def _refuse_if_halted(self) -> None:
        if self.halted:
            raise KniHaltedError(None, "halted; recover() before moving again")

    def _freeze_and_raise(self, exc: BaseException) -> NoReturn:
        with contextlib.suppress(KniError):  # the link is gone: nothing more can be sent
            self.stop()
        if isinstance(exc, KniHaltedError) or not self.halted:
            raise exc
        raise KniHaltedError(None, f"halted during work ({exc})") from exc
