"""The KNI arm (``katanad.arm.kni_arm`` over ``katanad.drivers.kni``) against the emulator's KNI
controller on a loopback socket and on a pty pair: start-up, calibration, synchronised moves,
collisions, halts from another thread, and a link that drops, cuts and garbles replies."""

from __future__ import annotations

import dataclasses
import os
import shutil
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
from stock_arm import AT_THE_STOPS

from katanad.arm.interface import JointState
from katanad.arm.kni_arm import KniArm
from katanad.arm.kni_store import KniStore
from katanad.drivers.emulator.arm import ArmEmulator
from katanad.drivers.emulator.kni_server import KniSerialServer, KniServer, open_pty
from katanad.drivers.errors import ArmCollisionError, ArmHaltedError, DriverInputError
from katanad.drivers.katana.config import ArmSettings
from katanad.drivers.kni.controller import KniNotHomedError
from katanad.drivers.kni.errors import ControllerError
from katanad.drivers.kni.link import KniLinkError, SerialLine, TcpAddress
from katanad.emulation.physics import TruthPhysics
from katanad.emulation.truth import emulator_truth
from katanad.protocols.katana450 import KNI_CONFIG

TARGET = np.array([20.0, 40.0, -30.0, -60.0, -60.0])


#: Model angles of the mechanical stops: an arm switched on there calibrates at once.


def _emulator(speed: float, power_on_q_deg: np.ndarray | None = None) -> ArmEmulator:
    channel = f"kni-test-{os.getpid()}-{time.monotonic_ns()}"
    truth = emulator_truth(None)
    if power_on_q_deg is not None:
        truth = dataclasses.replace(truth, power_on_q_deg=power_on_q_deg)
    return ArmEmulator(channel, TruthPhysics(truth), speed=speed)


@pytest.fixture
def config(tmp_path: Path) -> Path:
    path = tmp_path / "arm.cfg"
    shutil.copyfile(KNI_CONFIG, path)
    return path


Rig = tuple[ArmEmulator, KniServer, KniArm]


@contextmanager
def _connected(
    config: Path,
    speed: float = 0.0,
    power_on_q_deg: np.ndarray | None = None,
    settings: ArmSettings | None = None,
    homed: bool = True,
) -> Iterator[Rig]:
    """The emulated arm behind its KNI controller, the KNI arm connected to it (enabled and
    calibrated unless ``homed`` is False)."""
    with (
        _emulator(speed, power_on_q_deg) as emulator,
        KniServer(emulator) as server,
        KniArm(TcpAddress("127.0.0.1", server.port), KniStore(config), settings) as arm,
    ):
        if homed:
            arm.enable()
            arm.home()
        yield emulator, server, arm


@pytest.fixture
def instant(config: Path) -> Iterator[Rig]:
    """Instant motion, straight after power-on: not yet calibrated."""
    with _connected(config, homed=False) as rig:
        yield rig


@pytest.fixture
def homed(config: Path) -> Iterator[Rig]:
    """Instant motion, enabled and calibrated."""
    with _connected(config) as rig:
        yield rig


def test_an_arm_after_power_on_must_be_calibrated_before_it_moves(
    instant: Rig,
) -> None:
    _, _, arm = instant
    assert arm.needs_homing()
    arm.enable()
    with pytest.raises(KniNotHomedError, match="joint 1"):
        arm.move_to(TARGET)
    arm.home()
    assert not arm.needs_homing()


def test_a_move_reaches_its_target_in_model_angles(homed: Rig) -> None:
    emulator, _, arm = homed
    state = arm.move_to(TARGET)
    assert np.allclose(state.q_deg, TARGET, atol=0.1)
    assert state.target_reached and state.holding
    counts, _ = emulator.motor_state()  # the emulator's truth: where the motors really are
    assert np.allclose(arm.mapping.to_model(counts), TARGET, atol=0.1)


def test_a_target_outside_the_joint_limits_is_refused_before_anything_is_sent(homed: Rig) -> None:
    _, _, arm = homed
    with pytest.raises(DriverInputError, match="joint 2"):
        arm.move_to(np.array([0.0, 130.0, 0.0, 0.0, 0.0]))


def test_the_controllers_refusal_names_the_motor(
    instant: Rig,
) -> None:
    _, _, arm = instant
    with pytest.raises(ControllerError) as info:
        arm.controller.link.command(b"C" + bytes([3, 24]) + (32000).to_bytes(2, "big"))
    assert info.value.axis == 3


def test_a_collision_holds_the_arm_and_names_the_joint(config: Path) -> None:
    with _connected(config, speed=20.0) as (emulator, _, arm):
        emulator.force_following_error(4)
        with pytest.raises(ArmCollisionError, match="joint 4"):
            arm.move_to(TARGET)
        arm.recover()
        state = arm.move_to(TARGET)
        assert np.allclose(state.q_deg, TARGET, atol=0.1)


def test_a_move_tells_each_state_it_polls_and_one_that_raises_leaves_the_arm_holding(
    config: Path,
) -> None:
    settings = ArmSettings(velocity_deg_s=60.0)
    with _connected(config, 4.0, AT_THE_STOPS, settings) as (_, _, arm):
        seen: list[JointState] = []
        arrived = arm.move_to(TARGET, on_state=seen.append)
        assert len(seen) >= 2 and not seen[0].holding  # told while moving, not only at the end
        np.testing.assert_array_equal(seen[-1].counts, arrived.counts)

        def broken(_state: JointState) -> None:
            raise RuntimeError("a viewer's bug")

        with pytest.raises(RuntimeError, match="a viewer's bug"):
            arm.move_to(np.array(AT_THE_STOPS), on_state=broken)
        deadline = time.monotonic() + 5.0
        while not (held := arm.read_positions()).holding:  # frozen where it was
            assert time.monotonic() < deadline, held
            time.sleep(0.05)
        time.sleep(0.2)
        assert np.array_equal(arm.read_positions().counts, held.counts)
        assert not np.allclose(held.q_deg, AT_THE_STOPS, atol=1.0)  # stopped on the way


def test_a_halt_from_another_thread_stops_a_move_and_latches(config: Path) -> None:
    settings = ArmSettings(velocity_deg_s=10.0)
    with _connected(config, 1.0, AT_THE_STOPS, settings) as (_, _, arm):
        timer = threading.Timer(0.5, arm.halt)
        timer.start()
        try:
            with pytest.raises(ArmHaltedError):
                arm.move_to(TARGET)
        finally:
            timer.join()
        deadline = time.monotonic() + 5.0
        while not (held := arm.read_positions()).holding:  # braking to rest
            assert time.monotonic() < deadline, held
            time.sleep(0.05)
        time.sleep(0.3)
        assert np.array_equal(arm.read_positions().counts, held.counts)  # holding still
        assert not np.allclose(held.q_deg, TARGET, atol=1.0)  # stopped on the way
        with pytest.raises(ArmHaltedError):
            arm.move_to(TARGET)
        arm.recover()
        assert np.allclose(arm.move_to(TARGET, velocity_deg_s=200).q_deg, TARGET, atol=0.1)


@pytest.mark.parametrize("fault", ["drop_requests", "cut_replies", "corrupt_replies"])
def test_a_lost_or_garbled_reply_is_retried(instant: Rig, fault: str) -> None:
    _, server, arm = instant
    arm.controller.link.reply_timeout_s = 0.2
    getattr(server.faults, fault)(2)  # two bad tries; the third answers
    state = arm.read_positions()
    assert state.counts.shape == (5,)


def test_a_controller_that_stays_silent_is_a_lost_link(
    instant: Rig,
) -> None:
    _, server, arm = instant
    arm.controller.link.reply_timeout_s = 0.1
    server.faults.drop_requests(10)
    with pytest.raises(KniLinkError, match="after 4 tries"):
        arm.read_positions()
    with pytest.raises(KniLinkError, match="link is down"):
        arm.read_positions()


def test_a_closed_connection_is_a_lost_link_at_once(
    instant: Rig,
) -> None:
    _, server, arm = instant
    server.disconnect()
    with pytest.raises(KniLinkError, match="closed"):
        for _ in range(5):  # the close may race one last reply
            arm.read_positions()


def test_the_same_arm_over_a_serial_line(config: Path) -> None:
    master, slave = open_pty()
    try:
        with _emulator(0) as emulator, KniSerialServer(emulator, master):
            line = SerialLine(os.ttyname(slave))
            with KniArm(line, KniStore(config)) as arm:
                arm.enable()
                arm.home()
                assert np.allclose(arm.move_to(TARGET).q_deg, TARGET, atol=0.1)
    finally:
        os.close(slave)
        os.close(master)


def test_a_late_reply_is_never_taken_for_the_next_commands_answer(homed: Rig) -> None:
    emulator, server, arm = homed
    arm.move_to(TARGET)
    link = arm.controller.link
    link.reply_timeout_s = 0.2
    server.faults.delay_replies(0.3)  # each answer comes after its try has given up
    first = arm.read_positions()
    server.faults.delay_replies(0.0)
    for _ in range(3):  # positions and statuses as the emulator has them, not a stale reply
        state = arm.read_positions()
        counts, _ = emulator.motor_state()
        assert np.allclose(state.counts, counts, atol=1)
        assert state.holding
    assert np.array_equal(first.counts, state.counts)


def test_recover_rearms_a_crashed_motor_without_switching_it_off(config: Path) -> None:
    with _connected(config, speed=20.0) as (emulator, _, arm):
        emulator.force_following_error(3)
        with pytest.raises(ArmCollisionError, match="joint 3"):
            arm.move_to(TARGET)
        arm.halt()  # the service latched a halt as well
        arm.recover()
        # re-armed: every drive on again (enabled, or holding in its quick stop)
        assert all(emulator.drives[j].state in ("enabled", "quick_stop") for j in range(1, 6))
        assert not arm.halted
        assert np.allclose(arm.move_to(TARGET).q_deg, TARGET, atol=0.1)


def test_a_halt_during_recover_stays_latched(homed: Rig) -> None:
    _, _, arm = homed
    controller = arm.controller
    read = controller.read_positions

    def halted_meanwhile() -> object:  # the service's halt lands while recover() runs
        controller.request_halt()
        return read()

    controller.read_positions = halted_meanwhile  # type: ignore[method-assign]
    arm.recover()
    controller.read_positions = read  # type: ignore[method-assign]
    assert arm.halted
    with pytest.raises(ArmHaltedError):
        arm.move_to(TARGET)
