"""One emulated joint's CiA 402 drive: state machine, profile-position and homing motion, encoder.

Positions are fractional encoder counts in the referenced frame; the drive's motion is evaluated
lazily from the emulated clock whenever something samples it.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..katana import cia402 as co
from ..katana.cia402 import Control, Status
from ..katana.encoding import ENCODER_OFFSET
from .faults import Faults
from .motion import Brake, Clock, Trapezoid, hold
from .registers import Registers

_HOLD_ERROR_COUNTS = 2.0  # a settled servo sits within this of its target
_STATE_BITS = {
    "switch_on_disabled": co.SWITCH_ON_DISABLED_STATE,
    "ready": co.READY_TO_SWITCH_ON_STATE,
    "switched_on": co.SWITCHED_ON_STATE,
    "enabled": co.OPERATION_ENABLED_STATE,
    "quick_stop": co.QUICK_STOP_ACTIVE_STATE,
    "fault": co.FAULT_STATE,
}

#: How a drive reports a fault: ``emcy(error_code, error_register)`` sends its EMCY.
EmcySender = Callable[[int, int], None]


@dataclass(frozen=True)
class MotionRecord:
    """The last move a joint started: when (emulated s), how long its profile takes, to where."""

    start: float
    duration: float
    target: int


class Drive:
    """Joint ``joint``'s drive, powered on with its motor at ``start_counts`` (unreferenced)."""

    def __init__(
        self,
        joint: int,
        regs: Registers,
        start_counts: float,
        *,
        clock: Clock,
        faults: Faults,
        rng: np.random.Generator,
        emcy: EmcySender,
    ) -> None:
        self.joint = joint
        self.i = joint - 1
        self.regs = regs
        self.clock = clock
        self.faults = faults
        self.rng = rng
        self.emcy = emcy
        self.state = "switch_on_disabled"
        self.controlword = 0
        self.segment: Trapezoid | Brake = hold(start_counts)
        self.t0 = clock.now()
        self.target = round(start_counts)
        self.direction = 1.0  # sign of the last travel in encoder counts (backlash side)
        self.referenced = False
        self.encoder_shift = -round(start_counts)  # unreferenced encoders read 0 at power-on
        self.blocked_at: float | None = None
        self.following_error = False
        self.internal_limit = False
        self.set_point_ack = False
        self.homing = False
        #: Whether blocking beyond the following-error window faults the drive (a collision);
        #: off, a blocked joint stays pressed at the obstacle (KNI's collision detection, ``A``).
        self.detects_collisions = True
        self.record = MotionRecord(self.t0, 0.0, self.target)

    # -- motion ----------------------------------------------------------------------------

    def physical(self) -> float:
        """The motor's true position (fractional counts in the referenced frame), now."""
        pos, _ = self._evaluate()
        return pos

    def _evaluate(self) -> tuple[float, float]:
        pos, vel = self.segment.at(self.clock.since(self.t0))
        if self.blocked_at is not None and (pos - self.blocked_at) * self._travel_sign() > 0:
            window = self.regs.get(co.FOLLOWING_ERROR_WINDOW)
            blocked = self.blocked_at
            if abs(pos - blocked) > window and self.state != "fault" and self.detects_collisions:
                self._fault(co.EMCY_FOLLOWING_ERROR, blocked)
            return blocked, 0.0
        if self.homing and self.segment.duration <= self.clock.since(self.t0):
            self._homing_done()
        return pos, vel

    def sample(self) -> tuple[float, float, bool]:
        """(position, velocity, whether the current profile has run out), now: for a front end
        that reports motion rather than statuswords (KNI)."""
        pos, vel = self._evaluate()
        return pos, vel, self.clock.since(self.t0) >= self.segment.duration

    def set_encoder(self, counts: int) -> None:
        """The encoder reads ``counts`` here from now on, and counts as referenced (KNI's
        "set actual position", how its older calibration references a joint)."""
        self.encoder_shift = counts - round(self.physical())
        self.referenced = True

    def _travel_sign(self) -> float:
        seg = self.segment
        return math.copysign(1.0, seg.p1 - seg.p0) if isinstance(seg, Trapezoid) else 0.0

    def _start(self, target: float, velocity: float) -> None:
        now = self.clock.now()
        here = self.physical()
        accel = float(self.regs.get(co.PROFILE_ACCELERATION))
        decel = float(self.regs.get(co.PROFILE_DECELERATION))
        self.segment = Trapezoid(here, target, max(velocity, 1.0), max(accel, 1.0), max(decel, 1.0))
        self.t0 = now
        self.record = MotionRecord(now, self.segment.duration, self.target)
        # A move within the servo's hold band (a pose re-commanded where it is held: both ends
        # within _HOLD_ERROR_COUNTS of one target) keeps the play on the side the last real
        # travel took it to: such a move is shorter than the play of every joint in the truth
        # files (4-21 counts), so a real gear train would not cross it either (a play under 4
        # counts would be crossed, which this model does not do). Turning the side on a settling
        # residual's sign would flip it at random on every retried pose.
        if abs(target - here) > 2 * _HOLD_ERROR_COUNTS:
            self.direction = math.copysign(1.0, target - here)
        self.blocked_at = None
        if self.joint in self.faults.collisions:
            self.faults.collisions.discard(self.joint)
            self.blocked_at = here + 0.5 * (target - here)

    def _stop(self, deceleration: float) -> None:
        pos, vel = self._evaluate()
        self.segment = Brake(pos, vel, max(deceleration, 1.0))
        self.t0 = self.clock.now()
        self.homing = False

    def _fault(self, code: int, position: float) -> None:
        self.state = "fault"
        self.following_error = code == co.EMCY_FOLLOWING_ERROR
        self.segment = hold(position)
        self.t0 = self.clock.now()
        self.blocked_at = None
        self.homing = False
        self.emcy(code, 0x80)

    def _new_set_point(self) -> None:
        """Controlword bit 4 rose in OPERATION ENABLED: start the move or the homing run."""
        if self.mode == co.MODE_HOMING:
            self.target = int(ENCODER_OFFSET[self.i])
            self._start(ENCODER_OFFSET[self.i], float(self.regs.get(co.PROFILE_VELOCITY)))
            # Only now: the start samples the old segment, which would count as a finished run.
            self.homing = True
            return
        # Statusword bit 12 is the set-point acknowledge in profile position only; in homing mode
        # it means homing attained (CiA 402), which the run itself sets when it ends.
        self.set_point_ack = True
        lower, upper = (self.regs.get(co.SOFTWARE_LIMITS, s) for s in (1, 2))
        raw = int(self.regs.get(co.TARGET_POSITION)) - self.encoder_shift
        target = min(max(raw, lower), upper)
        self.internal_limit = target != raw
        self.target = target
        residual = self.rng.uniform(-_HOLD_ERROR_COUNTS, _HOLD_ERROR_COUNTS)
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
        status = _STATE_BITS[self.state] | Status.VOLTAGE_ENABLED | Status.REMOTE
        settled = vel == 0.0 and self.clock.since(self.t0) >= self.segment.duration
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
