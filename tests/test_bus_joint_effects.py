"""The joint nodes' joint effects (0x2103: compliance, backlash) as part of the stored model: the
motor-bus driver against the emulator, over both transports (virtual and socketcand), and an arm
whose firmware predates the object."""

from __future__ import annotations

import json
import uuid
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pytest
from bus_fixtures import sdo_downloads
from model_write import EFFECTS_A, EFFECTS_B
from plain_canopen import plain_network

from katanad.arm.coding import SOFT_LIMITS_COUNTS, link_records
from katanad.drivers.emulator.arm import ArmEmulator
from katanad.drivers.emulator.registers import memory_key
from katanad.drivers.katana import cia402 as co
from katanad.drivers.katana.arm import KatanaArm
from katanad.drivers.katana.config import ArmSettings, BusConfig
from katanad.drivers.katana.errors import ParameterWriteError
from katanad.drivers.katana.model_store import ARM_CONVENTION, WRITING_STAMP, StoredRecords
from katanad.emulation.physics import TruthPhysics
from katanad.kinematics.model import NOMINAL, PAPER_TABLE2, parameters_from_mapping
from katanad.protocols.katana450 import eds_for_node

if TYPE_CHECKING:
    from bus_fixtures import Rig

pytest_plugins = ("bus_fixtures",)

SETTINGS = ArmSettings(heartbeat_ms=100, boot_timeout_s=3.0)
CALIBRATED = link_records(parameters_from_mapping(PAPER_TABLE2))
OTHER = link_records(parameters_from_mapping(PAPER_TABLE2) + 0.01)
#: CALIBRATED as the nodes hold it (REAL32).
CALIBRATED_STORED = {n: tuple(float(v) for v in np.float32(r)) for n, r in CALIBRATED.items()}
ZERO = dict.fromkeys(co.JOINT_NODES, (0.0, 0.0))
STAMP = 1_800_000_000


def _driver(bus: BusConfig) -> KatanaArm:
    return KatanaArm(bus, SOFT_LIMITS_COUNTS, SETTINGS)


def _same(a: StoredRecords, b: StoredRecords) -> None:
    """Two reads of the arm's model agree in every stored value."""
    assert dict(a.records) == dict(b.records)
    assert dict(a.effects) == dict(b.effects)
    assert (a.stamps, a.calibration_ids) == (b.stamps, b.calibration_ids)


def _observed_effects(channel: str) -> dict[int, tuple[float, float]]:
    """Every joint node's 0x2103 as a plain canopen client on the channel reads it."""
    network = plain_network()
    nodes = {n: network.add_node(n, str(eds_for_node(n))) for n in co.JOINT_NODES}
    network.connect(interface="virtual", channel=channel)
    try:
        return {
            n: (float(node.sdo[co.JOINT_EFFECTS][1].raw), float(node.sdo[co.JOINT_EFFECTS][2].raw))
            for n, node in nodes.items()
        }
    finally:
        network.disconnect()


def test_joint_effects_are_written_with_the_model_read_back_and_survive_a_power_cycle(
    rig: Rig,
) -> None:
    position, rotation = rig.emulator.true_tool_pose()
    with _driver(rig.bus) as driver:
        assert driver.records is not None
        assert dict(driver.records.effects) == ZERO and driver.records.effects_supported
        written = driver.write_model(CALIBRATED, 7, stamp=STAMP, effects=EFFECTS_A)
        assert dict(written.effects) == EFFECTS_A and written.effects_supported
        assert sorted(written.effects) == list(co.JOINT_NODES)  # the gripper holds none
        _same(driver.read_model(), written)
        assert driver.records == written
    assert _observed_effects(rig.channel) == EFFECTS_A  # what the nodes really hold
    # The emulated arm is what its truth says, whatever its store holds.
    np.testing.assert_array_equal(rig.emulator.true_tool_pose()[0], position)
    np.testing.assert_array_equal(rig.emulator.true_tool_pose()[1], rotation)
    memory = json.loads((rig.state_dir / "katana-nvm.json").read_text(encoding="utf-8"))
    assert memory_key(co.JOINT_EFFECTS, 1) in memory["3"]
    assert memory_key(co.JOINT_EFFECTS, 1) not in memory["6"]  # the gripper has no 0x2103
    rig.restart()
    with _driver(rig.bus) as driver:
        assert driver.records is not None
        _same(driver.records, written)


def test_a_geometric_write_clears_the_effects_an_earlier_calibration_left(rig: Rig) -> None:
    with _driver(rig.bus) as driver:
        driver.write_model(CALIBRATED, 1, stamp=STAMP, effects=EFFECTS_A)
        geometric = driver.write_model(CALIBRATED, 2, stamp=STAMP + 1)  # effects None: zero
        assert dict(geometric.effects) == ZERO
        _same(driver.read_model(), geometric)
    rig.restart()
    with _driver(rig.bus) as driver:
        assert driver.records is not None
        _same(driver.records, geometric)


def test_a_change_of_effects_alone_is_sent_where_it_differs_under_the_writing_stamp(
    rig: Rig,
) -> None:
    changed = dict(EFFECTS_A) | {3: (EFFECTS_A[3][0], EFFECTS_B[3][1])}  # joint 3's backlash
    with _driver(rig.bus) as driver:
        driver.write_model(CALIBRATED, 1, stamp=STAMP, effects=EFFECTS_A)
        with sdo_downloads(rig.channel) as sent:
            written = driver.write_model(CALIBRATED, 1, stamp=STAMP + 1, effects=changed)
        assert dict(written.effects) == changed
    to_node_3 = [(index, sub) for node, index, sub, _ in sent if node == 3]
    assert to_node_3 == [
        (co.CALIBRATION_STAMP, 0),  # WRITING_STAMP first ...
        (co.JOINT_EFFECTS, 2),  # ... the one value that differs ...
        (co.CALIBRATION_STAMP, 0),  # ... the new stamp last ...
        (co.STORE_PARAMETERS, 1),  # ... then stored
    ]
    assert [
        value for node, index, _, value in sent if (node, index) == (3, co.CALIBRATION_STAMP)
    ] == [
        WRITING_STAMP,
        STAMP + 1,
    ]
    for node in (1, 2, 4, 5, 6):  # nothing of their model changed but the stamp
        assert [(i, s) for n, i, s, _ in sent if n == node] == [
            (co.CALIBRATION_STAMP, 0),
            (co.STORE_PARAMETERS, 1),
        ]


def test_an_effects_write_refused_half_way_rolls_back_every_nodes_effects_and_record(
    rig: Rig,
) -> None:
    with _driver(rig.bus) as driver:
        first = driver.write_model(CALIBRATED, 1, stamp=STAMP, effects=EFFECTS_A)
        rig.emulator.refuse_sdo_write(4, co.JOINT_EFFECTS)
        with pytest.raises(ParameterWriteError, match="restored") as info:
            driver.write_model(OTHER, 2, stamp=STAMP + 1, effects=EFFECTS_B)
        outcome = info.value.outcome
        held = driver.read_model()
    assert info.value.node == 4 and "writing the stored model, 0x2103:1" in str(info.value)
    assert outcome.unchanged and not outcome.bus_lost
    assert outcome.rolled_back == (1, 2, 3, 4)  # node 4 had its stamp and record changed
    assert "the arm holds the OLD set in every node, in use and stored" in str(info.value)
    _same(held, first)
    assert held.mixed() is None
    rig.restart()  # what was stored is the first model, effects and all, on every node
    with _driver(rig.bus) as driver:
        assert driver.records is not None
        _same(driver.records, first)


def test_a_memory_stored_without_the_effects_object_brings_them_up_as_zero(
    tmp_path: Path,
) -> None:
    # A non-volatile memory stored by nodes without 0x2103: record, stamp, id and the model
    # convention (the arm's own: a memory from before 0x2104 too is refused, see
    # test_bus_model_convention.py).
    old = {
        str(n): {memory_key(co.LINK_PARAMETERS, s): v for s, v in enumerate(CALIBRATED[n], 1)}
        | {memory_key(co.CALIBRATION_STAMP, 0): STAMP, memory_key(co.CALIBRATION_ID, 0): 5}
        | {memory_key(co.MODEL_CONVENTION, 0): ARM_CONVENTION}
        for n in co.ALL_NODES
    }
    (tmp_path / "katana-nvm.json").write_text(json.dumps(old), encoding="utf-8")
    channel = f"katanad-effects-{uuid.uuid4().hex}"
    with (
        ArmEmulator(channel, TruthPhysics(), speed=0, state_dir=tmp_path),
        _driver(BusConfig("virtual", channel)) as driver,
    ):
        assert driver.records is not None
        assert dict(driver.records.effects) == ZERO and driver.records.effects_supported
        assert dict(driver.records.records) == CALIBRATED_STORED
        assert set(driver.records.calibration_ids.values()) == {5}


def test_an_arm_without_the_effects_object_reads_zeros_and_takes_only_a_geometric_model(
    tmp_path: Path,
) -> None:
    channel = f"katanad-effects-{uuid.uuid4().hex}"
    with (
        ArmEmulator(channel, TruthPhysics(), speed=0, state_dir=tmp_path, without_effects={4}),
        _driver(BusConfig("virtual", channel)) as driver,
    ):
        before = driver.records
        assert before is not None
        assert not before.effects_supported and dict(before.effects) == ZERO
        assert dict(before.records) == link_records(NOMINAL)  # the rest reads as ever
        only_joint_2 = ZERO | {2: (0.01, 0.0)}  # any non-zero effect, on any joint
        for effects in (EFFECTS_A, only_joint_2):
            with (
                sdo_downloads(channel) as sent,
                pytest.raises(ParameterWriteError, match="node 4 has no joint-effects") as info,
            ):
                driver.write_model(CALIBRATED, 2, stamp=STAMP, effects=effects)
            assert sent == []  # refused before anything was written
            assert info.value.node == 4 and info.value.outcome.unchanged
            assert "nothing was written" in str(info.value)
        _same(driver.read_model(), before)
        written = driver.write_model(CALIBRATED, 3, stamp=STAMP, effects=ZERO)
        assert not written.effects_supported and dict(written.effects) == ZERO
        _same(driver.read_model(), written)
        assert dict(written.records) == CALIBRATED_STORED
        geometric = driver.write_model(OTHER, 4, stamp=STAMP + 1)  # effects None
        assert not geometric.effects_supported
        _same(driver.read_model(), geometric)


def test_joint_effects_that_cannot_be_stored_are_refused_before_any_frame(rig: Rig) -> None:
    with _driver(rig.bus) as driver, sdo_downloads(rig.channel, every_request=True) as sent:
        for effects, message in (
            ({1: (0.0, 0.0)}, "one pair per joint node"),
            (ZERO | {6: (0.0, 0.0)}, "one pair per joint node"),
            (ZERO | {2: (0.01,)}, "node 2: joint effects are 2 values"),
            (ZERO | {5: (float("nan"), 0.0)}, "node 5 joint effect 0 = nan does not fit a REAL32"),
            (ZERO | {3: (0.0, 1e39)}, "node 3 joint effect 1 = 1e[+]39 does not fit a REAL32"),
        ):
            with pytest.raises(ValueError, match=message):
                driver.write_model(CALIBRATED, 2, stamp=STAMP, effects=effects)
    assert sent == []
