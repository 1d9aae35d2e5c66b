"""``halt()`` from a second thread while the driving thread moves the arm, over and over.

Each round one thread moves the arm back and forth, reading the encoders after every move (and
after every move a halt refused); another thread, at a random moment of that, calls ``halt()``
ten times in quick succession. Afterwards every drive
must be quick-stopped and the arm still, and every position sample the driver returned must be
exactly the answer to one SYNC: a bus recorder of its own keeps every TPDO the emulated nodes
sent, and a sample that mixed two SYNC rounds, or missed a joint, matches none of them.
"""

from __future__ import annotations

import itertools
import random
import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

import can
import numpy as np
import pytest

from katanad.arm.interface import JointState
from katanad.drivers.katana.cia402 import JOINT_NODES
from katanad.drivers.katana.config import ArmSettings
from katanad.drivers.katana.errors import HaltedError
from katanad.drivers.katana.motion import drive_state

if TYPE_CHECKING:
    from bus_fixtures import RigFactory

pytest_plugins = ("bus_fixtures",)

# Short moves, sharply accelerated: in emulated real time each takes about a tenth of a second,
# so a round's halts land before, during and between moves.
POSES = (np.array([35.0, 60.0, -45.0, 20.0, -90.0]), np.array([39.0, 56.0, -41.0, 16.0, -86.0]))
# 250 ms heartbeats: the emulated nodes share this process with the two threads under test, and
# on a loaded 2-core machine their heartbeat threads can wait a few hundred ms for the
# interpreter (a run on five workers lost one at 399 ms). Heartbeats are not under test here.
SETTINGS = ArmSettings(heartbeat_ms=250, boot_timeout_s=3.0, acceleration_deg_s2=800.0)
ROUNDS = 20
HALTS_PER_ROUND = 10
_TPDO_1 = 0x180  # position actual value (INTEGER32) + statusword (UNSIGNED16) of node n: 0x180 + n


class _TpdoRecorder(can.Listener):
    """The joints' TPDO 1 frames, in the order the nodes sent them."""

    def __init__(self) -> None:
        self.frames: list[tuple[int, int, int]] = []  # (joint, counts, statusword)
        self._lock = threading.Lock()

    def on_message_received(self, msg: can.Message) -> None:
        joint = msg.arbitration_id - _TPDO_1
        if joint in JOINT_NODES:
            counts = int.from_bytes(msg.data[0:4], "little", signed=True)
            with self._lock:
                self.frames.append((joint, counts, int.from_bytes(msg.data[4:6], "little")))

    def rounds(self) -> set[tuple[tuple[int, int], ...]]:
        """Every SYNC's answer: the emulated arm sends joints 1-5 in order for each SYNC."""
        with self._lock:
            frames = list(self.frames)
        out, current = set(), []
        for joint, counts, status in frames:
            if joint == JOINT_NODES[0]:
                current = []
            current.append((counts, status))
            if joint == JOINT_NODES[-1] and len(current) == len(JOINT_NODES):
                out.add(tuple(current))
        return out


def _answer(state: JointState) -> tuple[tuple[int, int], ...]:
    return tuple((int(c), int(s)) for c, s in zip(state.counts, state.status, strict=True))


def _settled(read: Callable[[], JointState]) -> JointState:
    """The first of two reads in a row that agree: the brake after a quick stop is over."""
    state = read()
    for _ in range(200):  # a generous bound: the quick stop brakes within a tenth of a second
        time.sleep(0.02)
        again = read()
        if np.array_equal(again.counts, state.counts):
            return again
        state = again
    raise AssertionError("the arm did not come to rest after the halt")


@pytest.mark.parametrize("speed", [0.0, 2.0], ids=["instant", "real-time-x2"])
def test_halt_from_another_thread_leaves_the_arm_holding_and_samples_whole(
    make_rig: RigFactory, speed: float
) -> None:
    rig = make_rig(speed=speed, at_the_stops=True)
    arm = rig.connect(settings=SETTINGS)
    arm.move_to(POSES[0])  # from the homing position: every later move is a short one
    recorder = _TpdoRecorder()
    listener = can.Bus(interface="virtual", channel=rig.channel)
    notifier = can.Notifier(listener, [recorder], timeout=0.05)
    rng = random.Random(11)
    samples: list[JointState] = []
    failures: list[BaseException] = []
    refusals = 0

    def move_and_read(halting: threading.Event) -> None:
        """Back and forth, reading the encoders after each move, until the halts are over; a
        refused move (halted) does not end it: its reads go on, racing the halts' SYNCs."""
        nonlocal refusals
        try:
            for i in itertools.count():
                if not halting.is_set():
                    return
                try:
                    samples.append(arm.move_to(POSES[i % 2]))
                except HaltedError:
                    refusals += 1
                samples.append(arm.read_positions())
        except BaseException as exc:  # reported by the test thread
            failures.append(exc)

    def halt_repeatedly(halting: threading.Event, delay: float) -> None:
        time.sleep(delay)
        for _ in range(HALTS_PER_ROUND):
            arm.halt()
            time.sleep(rng.uniform(0.0, 0.002))
        halting.clear()

    try:
        for _ in range(ROUNDS):
            halting = threading.Event()
            halting.set()
            delay = rng.uniform(0.0, 0.1 if speed == 0 else 0.3)
            mover = threading.Thread(target=move_and_read, args=(halting,))
            halter = threading.Thread(target=halt_repeatedly, args=(halting, delay))
            mover.start()
            halter.start()
            halter.join(timeout=30)
            mover.join(timeout=30)
            assert not mover.is_alive() and not halter.is_alive()
            assert failures == []
            assert arm.halted  # nothing but recover() lifts it
            held = _settled(arm.read_positions)
            samples.append(held)
            assert {drive_state(int(s)) for s in held.status} == {"QUICK STOP ACTIVE"}
            assert {rig.emulator.drives[j].state for j in JOINT_NODES} == {"quick_stop"}
            time.sleep(0.05)
            np.testing.assert_array_equal(arm.read_positions().counts, held.counts)  # still
            arm.recover()
    finally:
        notifier.stop()
        listener.shutdown()
    answers = recorder.rounds()
    whole = [s for s in samples if _answer(s) in answers]
    assert len(whole) == len(samples), [_answer(s) for s in samples if _answer(s) not in answers]
    assert refusals >= ROUNDS  # every round's halts caught the mover in a move or before one
