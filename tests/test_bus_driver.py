"""The Katana 450 driver against the emulator, over both transports (virtual and socketcand)."""

from __future__ import annotations

import threading
import time
from typing import TYPE_CHECKING

import numpy as np
import pytest
from plain_canopen import plain_network

from katanad.arm.canopen_arm import CanopenArm
from katanad.arm.coding import (
    SOFT_LIMITS_COUNTS,
    as_stored,
    counts_to_model,
    link_records,
    model_to_counts,
)
from katanad.arm.interface import JointState, StoredModel
from katanad.drivers.errors import DriverInputError
from katanad.drivers.katana import cia402 as co
from katanad.drivers.katana.arm import KatanaArm
from katanad.drivers.katana.config import ArmSettings
from katanad.drivers.katana.encoding import ENCODER_OFFSET
from katanad.drivers.katana.errors import (
    BusError,
    EmergencyError,
    FollowingError,
    LimitError,
    NodeLostError,
    NotHomedError,
    ParameterWriteError,
)
from katanad.kinematics.model import NOMINAL, PAPER_TABLE2, parameters_from_mapping
from katanad.protocols.katana450 import eds_for_node

if TYPE_CHECKING:
    from bus_fixtures import Rig, RigFactory

pytest_plugins = ("bus_fixtures",)

TARGET = np.array([35.0, 60.0, -45.0, -60.0, -90.0])
CALIBRATED = parameters_from_mapping(PAPER_TABLE2)


def _assert_same_model(a: StoredModel, b: StoredModel) -> None:
    np.testing.assert_array_equal(a.params, b.params)
    assert (a.stamps, a.calibration_ids) == (b.stamps, b.calibration_ids)


def _emulated_counts(rig: Rig) -> np.ndarray:
    return np.array([rig.emulator.drives[j].encoder() for j in co.JOINT_NODES])


def test_boot_goes_operational_and_reads_the_factory_model(rig: Rig) -> None:
    with rig.connect(home=False) as arm:
        assert all(node.nmt.state == "OPERATIONAL" for node in rig.emulator.nodes.values())
        assert all(d.state == "enabled" for d in rig.emulator.drives.values())
        np.testing.assert_array_equal(arm.model.params, as_stored(NOMINAL))
        assert set(arm.model.calibration_ids.values()) == {0}


def test_power_on_needs_homing_and_refuses_moves_until_homed(rig: Rig) -> None:
    arm = rig.connect(home=False)
    assert arm.needs_homing()
    with pytest.raises(NotHomedError):
        arm.move_to(TARGET)
    state = arm.home()
    assert not arm.needs_homing()
    np.testing.assert_array_equal(state.counts, ENCODER_OFFSET.astype(int))


def test_read_positions_counts_and_model_angles(rig: Rig, arm: CanopenArm) -> None:
    state = arm.read_positions()
    np.testing.assert_array_equal(state.counts, _emulated_counts(rig))
    np.testing.assert_allclose(state.q_deg, counts_to_model(state.counts))
    assert state.target_reached


def test_five_joint_move_starts_and_arrives_together(rig: Rig, arm: CanopenArm) -> None:
    state = arm.move_to(TARGET)
    records = [rig.emulator.motion_record(j) for j in co.JOINT_NODES]
    assert len({r.start for r in records}) == 1  # one SYNC started all five
    durations = np.array([r.duration for r in records])
    assert durations.min() > 1.0
    np.testing.assert_allclose(durations, durations.max(), rtol=2e-3)
    np.testing.assert_array_equal([r.target for r in records], model_to_counts(TARGET))
    assert np.all(np.abs(state.counts - model_to_counts(TARGET)) <= 2)  # held within 2 counts
    np.testing.assert_allclose(state.q_deg, TARGET, atol=0.02)


def test_a_move_takes_the_acceleration_it_is_given(rig: Rig, arm: CanopenArm) -> None:
    """The profile of one move, not the arm's settings: the service's campaigns move with the
    plan's acceleration while the arm keeps the service's own."""
    start = arm.read_positions().q_deg
    arm.move_to(TARGET)
    usual = max(rig.emulator.motion_record(j).duration for j in co.JOINT_NODES)
    arm.move_to(start)
    slow = arm.settings.acceleration_deg_s2 / 4
    arm.move_to(TARGET, acceleration_deg_s2=slow)
    gentle = max(rig.emulator.motion_record(j).duration for j in co.JOINT_NODES)
    # A trapezoid takes d/v + v/a: a quarter of the acceleration adds 3 v/a to the move.
    v, a = arm.settings.velocity_deg_s, arm.settings.acceleration_deg_s2
    assert gentle - usual == pytest.approx(3 * v / a, rel=0.02)
    with pytest.raises(DriverInputError, match="acceleration"):
        arm.move_to(start, acceleration_deg_s2=0.0)


def test_homing_in_emulated_time_ends_at_the_stops_only_when_the_joints_get_there(
    make_rig: RigFactory,
) -> None:
    """Homing attained (statusword bit 12 in homing mode) and the encoder referenced come when
    each joint reaches its stop, not when its run starts."""
    rig = make_rig(speed=40.0)
    arm = rig.connect(home=False)
    start = rig.emulator.clock.now()
    state = arm.home()
    runs = [rig.emulator.motion_record(j) for j in co.JOINT_NODES]
    assert all(run.duration > 0.5 for run in runs)  # emulated seconds of travel, each joint
    assert rig.emulator.clock.now() >= max(run.start + run.duration for run in runs) > start
    np.testing.assert_array_equal(state.counts, ENCODER_OFFSET.astype(int))
    assert not arm.needs_homing()


def test_move_in_emulated_time_arrives_together(make_rig: RigFactory) -> None:
    rig = make_rig(speed=40.0)
    arm = rig.connect()
    state = arm.move_to(TARGET)
    records = [rig.emulator.motion_record(j) for j in co.JOINT_NODES]
    assert state.target_reached
    assert rig.emulator.clock.now() >= records[0].start + max(r.duration for r in records)
    np.testing.assert_allclose(state.q_deg, TARGET, atol=0.02)


def test_a_move_tells_each_state_it_polls_on_the_way(make_rig: RigFactory) -> None:
    rig = make_rig(speed=40.0)
    arm = rig.connect()
    start = arm.read_positions().q_deg
    seen: list[JointState] = []
    arrived = arm.move_to(TARGET, on_state=seen.append)
    assert len(seen) >= 2 and not seen[0].target_reached  # told while moving, not only at the end
    np.testing.assert_array_equal(seen[-1].counts, arrived.counts)
    low, high = np.minimum(start, TARGET) - 0.05, np.maximum(start, TARGET) + 0.05
    assert all(np.all((low <= s.q_deg) & (s.q_deg <= high)) for s in seen)  # on the way


def test_an_on_state_that_raises_leaves_the_arm_holding(make_rig: RigFactory) -> None:
    rig = make_rig(speed=40.0)
    arm = rig.connect()

    def broken(_state: JointState) -> None:
        raise RuntimeError("a viewer's bug")

    with pytest.raises(RuntimeError, match="a viewer's bug"):
        arm.move_to(TARGET, on_state=broken)
    assert all(rig.emulator.drives[j].state == "quick_stop" for j in co.JOINT_NODES)
    deadline = time.monotonic() + 5.0
    held = arm.read_positions().counts
    while True:  # braking to rest at the quick-stop deceleration
        time.sleep(0.1)
        if np.array_equal(now := arm.read_positions().counts, held):
            break
        assert time.monotonic() < deadline, now
        held = now
    assert not np.allclose(counts_to_model(held), TARGET, atol=1.0)  # stopped on the way


def test_out_of_limit_target_is_refused_before_anything_moves(rig: Rig, arm: CanopenArm) -> None:
    before = [rig.emulator.motion_record(j) for j in co.JOINT_NODES]
    counts = _emulated_counts(rig)
    with pytest.raises(LimitError, match="joint 2") as info:
        arm.move_to(np.array([0.0, 130.0, 0.0, 0.0, 0.0]))
    assert info.value.node == 2
    assert [rig.emulator.motion_record(j) for j in co.JOINT_NODES] == before
    np.testing.assert_array_equal(_emulated_counts(rig), counts)


def test_collision_is_reported_with_its_joint_and_the_arm_holds(rig: Rig, arm: CanopenArm) -> None:
    rig.emulator.force_following_error(3)
    with pytest.raises(FollowingError, match="joint 3") as info:
        arm.move_to(TARGET)
    assert info.value.node == 3
    drives = rig.emulator.drives
    assert drives[3].state == "fault"
    assert all(drives[j].state == "quick_stop" for j in (1, 2, 4, 5))
    held = arm.read_positions().counts
    np.testing.assert_array_equal(arm.read_positions().counts, held)
    arm.recover()
    np.testing.assert_allclose(arm.move_to(TARGET).q_deg, TARGET, atol=0.02)


def test_lost_node_detected_within_three_heartbeat_periods(rig: Rig, arm: CanopenArm) -> None:
    arm.check()
    rig.emulator.silence(4)
    silenced = time.monotonic()
    with pytest.raises(NodeLostError, match="joint 4") as info:
        while True:
            arm.check()
            time.sleep(0.005)
    detected = time.monotonic() - silenced
    assert info.value.node == 4
    period = arm.settings.heartbeat_ms / 1000.0
    # The last beat came at most one period before the silence; the upper bound allows a loaded
    # machine's scheduler half a second of slack.
    assert 2 * period <= detected <= 3 * period + 0.5


def test_a_whole_bus_gone_quiet_is_named_within_three_heartbeat_periods(
    rig: Rig, arm: CanopenArm
) -> None:
    """No node beats, so the driver cannot tell at first a quiet bus from its own notifier
    being behind: it waits a period from the first check that found it so (checked here every
    5 ms), which still names the bus lost at 3 periods."""
    arm.check()
    for node in co.ALL_NODES:
        rig.emulator.silence(node)
    silenced = time.monotonic()
    with pytest.raises(NodeLostError, match="no heartbeat"):
        while True:
            arm.check()
            time.sleep(0.005)
    detected = time.monotonic() - silenced
    period = arm.settings.heartbeat_ms / 1000.0
    assert 2 * period <= detected <= 3 * period + 0.5


def test_node_lost_during_a_move_halts_the_others(make_rig: RigFactory) -> None:
    rig = make_rig(speed=1.0, at_the_stops=True)
    arm = rig.connect()
    timer = threading.Timer(0.1, rig.emulator.silence, (2,))
    timer.start()
    try:
        with pytest.raises(NodeLostError) as info:
            arm.move_to(TARGET)
    finally:
        timer.join()
    assert info.value.node == 2
    assert all(rig.emulator.drives[j].state == "quick_stop" for j in (1, 3, 4, 5))


def test_parameters_written_read_back_stored_and_survive_restart(rig: Rig, arm: CanopenArm) -> None:
    model = arm.write_model(CALIBRATED, calibration_id=7, stamp=1_765_520_000)
    np.testing.assert_array_equal(model.params, as_stored(CALIBRATED))
    assert set(model.calibration_ids.values()) == {7}
    assert set(model.stamps.values()) == {1_765_520_000}
    arm.close()
    rig.restart()
    again = rig.connect(home=False)
    np.testing.assert_array_equal(again.model.params, as_stored(CALIBRATED))
    assert again.model.calibration_ids == model.calibration_ids


@pytest.mark.parametrize(("node", "index"), [(4, co.LINK_PARAMETERS), (5, co.STORE_PARAMETERS)])
def test_failed_write_is_rolled_back(rig: Rig, arm: CanopenArm, node: int, index: int) -> None:
    first = arm.write_model(CALIBRATED, calibration_id=1)
    rig.emulator.refuse_sdo_write(node, index)
    with pytest.raises(ParameterWriteError, match="restored") as info:
        arm.write_model(NOMINAL + 0.01, calibration_id=2)
    assert info.value.node == node
    _assert_same_model(arm.read_model(), first)
    arm.close()
    rig.restart()  # what was stored is the first set, on every node
    _assert_same_model(rig.connect(home=False).read_model(), first)


def test_lost_frames_are_retried(rig: Rig, arm: CanopenArm) -> None:
    rig.emulator.drop_frames(0x580 + 2)  # one SDO response
    rig.emulator.drop_frames(0x180 + 3)  # one TPDO
    _assert_same_model(arm.read_model(), arm.model)
    np.testing.assert_array_equal(arm.read_positions().counts, _emulated_counts(rig))


def test_silent_bus_is_a_boot_error(rig: Rig) -> None:
    for node in co.ALL_NODES:
        rig.emulator.silence(node)
    with pytest.raises(BusError, match="boot-up"):
        rig.connect(home=False, settings=ArmSettings(boot_timeout_s=0.3))


def test_no_thread_left_after_close(make_rig: RigFactory) -> None:
    before = set(threading.enumerate())
    rig = make_rig()
    arm = rig.connect()
    arm.move_to(TARGET)
    rig.close()
    assert set(threading.enumerate()) == before


def test_emcy_is_reported_with_its_node_and_code(rig: Rig, arm: CanopenArm) -> None:
    rig.emulator.nodes[2].emcy.send(0x4310, 0x08)  # drive over-temperature
    with pytest.raises(EmergencyError, match=r"joint 2.*0x4310") as info:
        for _ in range(100):
            arm.check()
            time.sleep(0.01)
    assert (info.value.node, info.value.code) == (2, 0x4310)
    arm.check()  # reported once


def test_slow_nodes_still_answer(rig: Rig, arm: CanopenArm) -> None:
    rig.emulator.delay_frames(0.01)  # every frame from the arm 10 ms late
    np.testing.assert_allclose(arm.move_to(TARGET).q_deg, TARGET, atol=0.02)


def test_bad_velocity_is_refused(rig: Rig, arm: CanopenArm) -> None:
    with pytest.raises(DriverInputError, match="velocity"):
        arm.move_to(TARGET, velocity_deg_s=0.0)


def test_a_halted_arm_refuses_to_move_until_recovered(rig: Rig, arm: CanopenArm) -> None:
    before = arm.read_positions()
    arm.halt()
    with pytest.raises(BusError, match="halted"):
        arm.move_to(TARGET)
    np.testing.assert_array_equal(arm.read_positions().counts, before.counts)  # nothing moved
    arm.recover()
    np.testing.assert_allclose(arm.move_to(TARGET).q_deg, TARGET, atol=0.02)


def _observed_limits(channel: str, node_id: int) -> tuple[int, int]:
    """A node's 0x607D as a plain canopen client on the channel reads it."""
    network = plain_network()
    node = network.add_node(node_id, str(eds_for_node(node_id)))
    network.connect(interface="virtual", channel=channel)
    try:
        return int(node.sdo[co.SOFTWARE_LIMITS][1].raw), int(node.sdo[co.SOFTWARE_LIMITS][2].raw)
    finally:
        network.disconnect()


def test_the_driver_speaks_counts_and_records_and_keeps_the_limits_it_is_given(rig: Rig) -> None:
    home = ENCODER_OFFSET.astype(np.int64)  # homed, each joint stands at a mechanical stop
    narrow = SOFT_LIMITS_COUNTS.copy()
    narrow[1] = (home[1], home[1] + 1000)  # joint 2: its first 1000 counts off the stop
    with KatanaArm(rig.bus, narrow, ArmSettings(heartbeat_ms=100, boot_timeout_s=3.0)) as driver:
        assert _observed_limits(rig.channel, 2) == tuple(narrow[1])  # injected into the drive
        assert driver.records is not None
        assert dict(driver.records.records) == link_records(NOMINAL)  # raw, as the nodes hold
        driver.enable()
        np.testing.assert_array_equal(driver.home().counts, home)
        before = [rig.emulator.motion_record(j) for j in co.JOINT_NODES]
        with pytest.raises(LimitError, match=r"joint 2: target -29500 counts is outside"):
            driver.move_to(home + np.array([0, 1500, 0, 0, 0]))  # inside Table 1, not inside these
        assert [rig.emulator.motion_record(j) for j in co.JOINT_NODES] == before
        inward = np.sign(SOFT_LIMITS_COUNTS.mean(axis=1) - home).astype(np.int64)  # off the stops
        target = home + 900 * inward
        state = driver.move_to(target)
        assert np.all(np.abs(state.counts - target) <= 2) and not hasattr(state, "q_deg")
