"""The arm as katanad drives it, over whichever bus: model joint angles (deg, Table 1's joint
zero) and the 23-parameter kinematic model. The campaign, the service, ``katanad params`` and
verification use this interface only; ``katanad.arm.backends`` picks its implementation by the
plan's ``bus.kind``.

Life cycle: constructing an arm connects nothing. ``open()`` connects and boots it and allows
reading and writing the stored model; no drive is enabled by it. ``enable()`` powers the drives
(confirmed per drive); only an enabled arm moves. ``disable()`` takes the drives out of
operation; ``close()`` ends the connection and its threads, the arm keeps holding where it is.
As a context manager an arm opens on entry and closes on exit.

Thread contract: ``halt()`` and ``request_halt()`` are safe from any thread (``request_halt()``
sets a flag only, so it is safe from a signal handler too), and ``halted`` may be read from any
thread. Every other call belongs to the one thread that drives the arm, one call at a time.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Protocol, Self

import numpy as np
from numpy.typing import NDArray

from katanad.drivers.arrays import IntArray
from katanad.drivers.katana.config import ArmSettings
from katanad.kinematics.model import NO_EFFECTS, FloatArray


@dataclass(frozen=True)
class JointState:
    """All five joints sampled at one instant: encoder counts, each joint's status in its bus's
    terms (CANopen: the CiA 402 statusword; KNI: the motor status byte), the same positions as
    model joint angles, and what those statuses say in every bus's terms."""

    counts: IntArray  # (5,)
    status: NDArray[np.uint16]  # (5,)
    q_deg: FloatArray  # (5,)
    target_reached: bool  # every joint has settled on its target
    #: every joint is stopped on request and holds there (CANopen: quick stop active; KNI,
    #: whose status does not tell a freeze from an arrival: every motor holding, status 8)
    holding: bool


@dataclass(frozen=True)
class StoredModel:
    """The model the arm's store holds: the 23 parameters and the 10 joint effects
    (``katanad.kinematics.model.EFFECT_NAMES``; all zero for a geometric model), and per place
    the store keeps them (CANopen: each node, "1".."6"; KNI: the model file) the calibration
    stamp and id written with them."""

    params: FloatArray  # (23,)
    stamps: Mapping[str, int]
    calibration_ids: Mapping[str, int]
    #: None if the places agree; else what each holds (a write that did not complete, or a
    #: store changed behind katanad's back).
    disagreement: str | None = None
    effects: FloatArray = field(default_factory=lambda: NO_EFFECTS)  # (10,)
    #: False where the store has no place for joint effects (CANopen nodes whose firmware
    #: predates object 0x2103): they read as zero, and only a geometric model can be written.
    effects_supported: bool = True

    def mixed(self) -> str | None:
        """None if the store holds one model; else what each place holds."""
        return self.disagreement


@dataclass(frozen=True)
class ArmIdentity:
    """What the arm says it is, as ``open()`` read it: the bus, a line on its controller, one
    per device katanad reads an identity from (each CANopen node; a KNI controller's master),
    and whatever does not match the arm katanad's object map and protocol describe."""

    bus: str
    controller: str
    devices: Mapping[str, str] = field(default_factory=dict)
    problems: tuple[str, ...] = ()


class Arm(Protocol):
    """One connection to an arm (see the module docstring for the life cycle and threads)."""

    #: The driver's behaviour (heartbeat period, default velocity and acceleration, timeouts).
    settings: ArmSettings

    @property
    def model(self) -> StoredModel:
        """The stored model as ``open()`` read it, then as the last ``write_model()`` left it."""

    @property
    def identity(self) -> ArmIdentity:
        """What the arm said it is when it was opened."""

    @property
    def joint_limits_deg(self) -> FloatArray:
        """Each joint's range in model angles (5, 2): rows joints 1..5, columns (lower, upper),
        as the arm holds it (a KNI arm's configuration, a CANopen arm's soft limits). Every
        move is checked against it."""

    def open(self) -> None:
        """Connect and boot the arm and read its stored model; enables no drive."""

    def enable(self) -> None:
        """Enable every drive; each confirmed enabled, else a fault naming the joint."""

    def disable(self) -> None:
        """Take every drive out of operation; moves are refused until ``enable()``."""

    def close(self) -> None:
        """End the connection and its threads; the arm keeps holding where it is."""

    def __enter__(self) -> Self:
        """``open()``, then the arm."""

    def __exit__(self, *exc: object) -> None:
        """``close()``."""

    def check(self) -> None:
        """Raise the first pending fault (an emergency, a node fallen silent)."""

    def heartbeats(self) -> dict[int, tuple[float | None, int | None]]:
        """Per node: seconds since it was last heard and its state (None if never heard)."""

    def read_positions(self) -> JointState:
        """All joint positions, sampled at one instant."""

    def needs_homing(self) -> bool:
        """Whether any joint's encoder is unreferenced (after power-on, before ``home()``)."""

    def home(self, timeout_s: float | None = None) -> JointState:
        """The power-on calibration: every joint against its mechanical stop."""

    def move_to(
        self,
        q_deg: FloatArray,
        velocity_deg_s: float | None = None,
        timeout_s: float | None = None,
        acceleration_deg_s2: float | None = None,
        on_state: Callable[[JointState], None] | None = None,
    ) -> JointState:
        """Move all five joints to ``q_deg`` (model angles, inside the joint limits): start
        together, arrive together, with the profile given (the arm's settings where not). Any
        fault on the way leaves the arm holding, then raises. ``on_state`` is told each state
        the driver polls on the way (on this thread; what it raises halts the arm)."""

    def stop(self) -> None:
        """Quick-stop every joint; the next move goes on from there."""

    def halt(self) -> None:
        """Quick-stop and latch, from any thread: later moves are refused until ``recover()``."""

    def request_halt(self) -> None:
        """Ask for a halt, flags only (any thread, a signal handler): a move in progress
        quick-stops within one poll period; later moves are refused until ``recover()``."""

    @property
    def halted(self) -> bool:
        """Whether a halt is latched or asked for."""

    def recover(self) -> None:
        """Reset the drives' faults, lift the halt latch and enable the drives again."""

    def read_model(self) -> StoredModel:
        """The kinematic model stored in the arm."""

    def write_model(
        self,
        params: FloatArray,
        calibration_id: int,
        stamp: int | None = None,
        should_stop: Callable[[], bool] | None = None,
        effects: FloatArray | None = None,
    ) -> StoredModel:
        """Write, verify and store the 23 parameters and the 10 joint effects (None: zero, a
        geometric model, which clears what an earlier calibration stored): all or nothing (a
        ``ModelWriteError`` says what the arm holds if it did not complete). Returns what the
        arm now holds."""
