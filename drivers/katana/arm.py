"""The Katana 450 motor-bus client: CANopen (CiA 301 + 402 profile position) on any python-can bus.

It speaks the arm's own terms: encoder counts, CiA 402 statuswords, each node's raw 0x2100
link record (node -> 5 values) and each joint node's raw 0x2103 joint effects (node ->
compliance, backlash). What a count or a record means to a kinematic model is the application's
business, and so are the software limits: they come in, in counts, per joint.

Life cycle, explicit: constructing connects nothing; ``open()`` connects and boots the nodes
(NMT, identity, heartbeats, PDOs, drive configuration) and allows reading and writing the stored
model, with every drive left as it was; ``enable()`` runs the CiA 402 enable sequence and
confirms OPERATION ENABLED from each statusword; ``disable()`` takes the drives out of
operation; ``close()`` ends the bus threads (the drives keep holding).

Synchronous by design: every call runs to completion (or raises) on the caller's thread. The only
threads are the ones python-can and canopen own (the bus notifier), and ``close()`` ends them.
``halt()`` and ``request_halt()`` may be called from any other thread (``request_halt()`` also
from a signal handler); every other call belongs to the one thread that drives the arm.

Safety rules the code keeps:
- a target is checked against the software limits before any frame that could move the arm;
- all joints start on one SYNC and their profiles are scaled to arrive together;
- any fault seen while the arm moves (following error, EMCY, lost heartbeat, timeout) quick-stops
  every joint before the typed exception leaves, so the arm is left holding, never moving;
- a halt asked for from anywhere (``request_halt()``: a signal handler, another thread) is acted on
  by the thread driving the arm within one poll period (``poll_period_s``, 10 ms): it quick-stops
  every joint, raises ``HaltedError``, and every later move is refused until ``recover()``;
- a halt from another thread (``halt()``) quick-stops at once, and no frame of a move in progress
  can start the arm again after it (see ``motion``).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence

import numpy as np

from ..arrays import IntArray
from .cia402 import JOINT_NODES
from .config import ArmSettings, BusConfig
from .errors import BootError
from .link import JointSample, NodeIdentity, NodeLink
from .model_store import ModelStore, StoredRecords
from .motion import Motion


class KatanaArm:
    """One connection to a Katana 450 motor bus (see the module docstring for the life cycle and
    the thread contract). ``soft_limits``: per joint (min, max) encoder counts, shape (5, 2);
    written to the drives (0x607D) and checked before every move.

    As a context manager it opens on entry and closes on exit.
    """

    def __init__(
        self, bus: BusConfig, soft_limits: IntArray, settings: ArmSettings | None = None
    ) -> None:
        limits = np.asarray(soft_limits)
        if limits.shape != (len(JOINT_NODES), 2) or not np.all(limits[:, 0] <= limits[:, 1]):
            raise ValueError(f"soft limits are (min, max) per joint, got {soft_limits!r}")
        self._link = NodeLink(bus, settings or ArmSettings())
        self._motion = Motion(self._link, limits.astype(np.int64))
        self._models = ModelStore(self._link)
        self._opened = False
        self.records: StoredRecords | None = None  # as read by open(), then as last written

    @property
    def settings(self) -> ArmSettings:
        return self._link.settings

    @settings.setter
    def settings(self, settings: ArmSettings) -> None:
        self._link.settings = settings

    @property
    def bus(self) -> BusConfig:
        return self._link.bus

    @property
    def identity(self) -> Mapping[int, NodeIdentity]:
        """Each node's identity (0x1018) as ``open()`` read it."""
        return self._link.identity

    # -- life cycle --------------------------------------------------------------------------

    def open(self) -> None:
        """Connect, boot every node and read the stored model (``records``). No drive is
        enabled. Opening an open arm does nothing."""
        if self._opened:
            return
        self._link.connect()
        try:
            self._link.boot(self._motion.soft_limits)
            self.records = self._models.read_model()
        except BaseException:
            self._link.close()
            raise
        self._opened = True

    def enable(self) -> None:
        """Enable every drive (CiA 402: shutdown, switch on, enable operation), each confirmed
        OPERATION ENABLED from its statusword (``EnableError`` naming the joint if not)."""
        self._require_open()
        self._motion.enable()

    def disable(self) -> None:
        """Take every drive out of operation (SWITCHED ON); moves are refused until
        ``enable()``."""
        self._require_open()
        self._motion.disable()

    def close(self) -> None:
        """Disconnect and stop every bus thread. The arm keeps holding where it is."""
        self._opened = False
        self._link.close()

    def __enter__(self) -> KatanaArm:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _require_open(self) -> None:
        if not self._opened:
            raise BootError(None, "the arm is not open; open() first")

    # -- state and faults --------------------------------------------------------------------

    def check(self) -> None:
        """Raise the first pending fault: an EMCY, or a node silent for 3 heartbeat periods."""
        self._link.check()

    def heartbeats(self) -> dict[int, tuple[float | None, int | None]]:
        """Per node: seconds since its last heartbeat and its NMT state (None if never heard)."""
        return self._link.heartbeats()

    def read_positions(self) -> JointSample:
        """All joint positions at once (one SYNC), in counts, with the statuswords."""
        self._link.check()
        return self._link.sample()

    def needs_homing(self) -> bool:
        """Whether any joint's encoder is unreferenced (after power-on, before calibration)."""
        return bool(self._link.unreferenced())

    # -- motion ------------------------------------------------------------------------------

    def move_to(
        self,
        target_counts: IntArray,
        velocity_deg_s: float | None = None,
        timeout_s: float | None = None,
        acceleration_deg_s2: float | None = None,
        on_sample: Callable[[JointSample], None] | None = None,
    ) -> JointSample:
        """Move all five joints to ``target_counts``; start together, arrive together (the
        profiles scaled by each joint's share of the longest travel). ``on_sample`` is told
        each sample polled on the way; whatever it raises halts the arm."""
        return self._motion.move_to(
            target_counts, velocity_deg_s, timeout_s, acceleration_deg_s2, on_sample
        )

    def home(self, timeout_s: float | None = None) -> JointSample:
        """KNI's power-on calibration: each joint in turn drives to its mechanical stop, where its
        encoder is set to ``encoderOffset`` (CiA 402 homing mode, vendor method -1)."""
        return self._motion.home(timeout_s)

    def stop(self) -> None:
        """Quick-stop all joints: each brakes and holds (a later move re-enables them)."""
        self._motion.stop()

    def halt(self) -> None:
        """Quick-stop and latch, from any thread: every later move is refused until
        ``recover()``, so a thread still running a campaign cannot lift the stop another thread
        asked for."""
        self._motion.halt()

    def request_halt(self) -> None:
        """Ask for a halt without touching the bus: safe from a signal handler and from any
        thread. A move or homing in progress quick-stops within one poll period and raises
        ``HaltedError``; a move asked for later is refused; ``recover()`` lifts it."""
        self._motion.request_halt()

    @property
    def halted(self) -> bool:
        """Whether a halt is latched (moves refused until ``recover()``)."""
        return self._motion.halted

    def recover(self) -> None:
        """Fault-reset and re-enable every joint (after a collision or EMCY has been dealt
        with); lifts the halt latch."""
        self._motion.recover()

    # -- the stored model (0x2100-0x2103) ----------------------------------------------------

    def read_model(self) -> StoredRecords:
        """Every node's stored record, stamp and calibration id, and every joint node's
        effects (``effects_supported`` False if a joint node has no 0x2103)."""
        return self._models.read_model()

    def write_model(
        self,
        records: Mapping[int, Sequence[float]],
        calibration_id: int,
        stamp: int | None = None,
        should_stop: Callable[[], bool] | None = None,
        effects: Mapping[int, Sequence[float]] | None = None,
    ) -> StoredRecords:
        """Write, verify and store every node's record (node -> 5 values) in all six nodes, and
        every joint node's effects (joint node -> compliance deg/N·m, backlash deg; None: all
        zero, a geometric model): all or nothing (see ``ModelStore.write_model``). Returns what
        the arm now holds."""
        self.records = self._models.write_model(
            records, calibration_id, stamp, should_stop, effects=effects
        )
        return self.records
