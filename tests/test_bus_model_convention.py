"""The joint convention every node stores with its model (0x2104): what a write marks, rolls back
and stores, and the refusal of a model an earlier katanad stored under its old convention (a
memory from before the object, a node whose firmware lacks it): never read as the arm's own."""

from __future__ import annotations

import json
import uuid
from pathlib import Path
from typing import TYPE_CHECKING

import pytest
from bus_fixtures import sdo_downloads
from cli import run_katanad
from emulator_process import emulator_process
from model_write import socketcand_plan
from plain_canopen import plain_network

from katanad.arm.coding import SOFT_LIMITS_COUNTS, link_records
from katanad.drivers.emulator.arm import ArmEmulator
from katanad.drivers.emulator.registers import memory_key
from katanad.drivers.katana import cia402 as co
from katanad.drivers.katana.arm import KatanaArm
from katanad.drivers.katana.config import ArmSettings, BusConfig
from katanad.drivers.katana.errors import ModelConventionError, ParameterWriteError
from katanad.drivers.katana.model_store import ARM_CONVENTION, WRITING_STAMP
from katanad.emulation.physics import TruthPhysics
from katanad.kinematics.model import NOMINAL, PAPER_TABLE2, parameters_from_mapping
from katanad.protocols.katana450 import eds_for_node

if TYPE_CHECKING:
    from bus_fixtures import Rig

pytest_plugins = ("bus_fixtures",)

SETTINGS = ArmSettings(heartbeat_ms=100, boot_timeout_s=3.0)
CALIBRATED = link_records(parameters_from_mapping(PAPER_TABLE2))
STAMP = 1_800_000_000
#: 0x2104's default: katanad's old joint convention, what a memory from before the object means.
OLD_CONVENTION = 1
WHY = (
    "its joint zeros theta1..theta5 are counted from another angle base",
    "cannot be converted exactly to the arm's convention",
)


def _driver(bus: BusConfig) -> KatanaArm:
    return KatanaArm(bus, SOFT_LIMITS_COUNTS, SETTINGS)


def _virtual(channel: str) -> BusConfig:
    return BusConfig("virtual", channel)


def _old_memory(directory: Path, stamp: int) -> dict[str, dict[str, float | int]]:
    """A non-volatile memory as the emulator stored it before 0x2104 (every node's record,
    stamp and id: a model katanad wrote then, or the factory's with stamp 0), saved there."""
    records = CALIBRATED if stamp else link_records(NOMINAL)
    memory = {
        str(n): {memory_key(co.LINK_PARAMETERS, s): v for s, v in enumerate(records[n], 1)}
        | {memory_key(co.CALIBRATION_STAMP, 0): stamp, memory_key(co.CALIBRATION_ID, 0): 5}
        for n in co.ALL_NODES
    }
    directory.mkdir(parents=True, exist_ok=True)
    (directory / "katana-nvm.json").write_text(json.dumps(memory), encoding="utf-8")
    return memory


def _conventions(channel: str) -> dict[int, int]:
    """Every node's 0x2104 as a plain canopen client on the channel reads it."""
    network = plain_network()
    nodes = {n: network.add_node(n, str(eds_for_node(n))) for n in co.ALL_NODES}
    network.connect(interface="virtual", channel=channel)
    try:
        return {n: int(node.sdo[co.MODEL_CONVENTION].raw) for n, node in nodes.items()}
    finally:
        network.disconnect()


def _never_old_on_the_way(sent: list[tuple[int, ...]], start: tuple[int, int]) -> None:
    """Walked download by download from ``start`` (stamp, convention), no node ever holds a
    written model (stamp non-zero, the writing stamp included) under another convention than
    the arm's: a write cut at any moment leaves an arm katanad can still open and put right."""
    held = dict.fromkeys(co.ALL_NODES, start)
    for node, index, _, value in sent:
        stamp, convention = held[node]
        if index == co.CALIBRATION_STAMP:
            stamp = value
        elif index == co.MODEL_CONVENTION:
            convention = value
        held[node] = stamp, convention
        assert stamp == 0 or convention == ARM_CONVENTION, (node, f"0x{index:04X}", sent)
    assert any(index == co.MODEL_CONVENTION for _, index, _, _ in sent)  # not a vacuous walk


def test_params_read_refuses_an_arm_whose_memory_predates_the_convention_object(
    tmp_path: Path,
) -> None:
    """`katanad params read` of an arm an earlier katanad wrote (the emulator's state file from
    before 0x2104): exit 1, naming the nodes and why, and the model neither printed nor saved."""
    state = tmp_path / "nvm"
    memory = _old_memory(state, STAMP)
    with emulator_process(state) as emu:
        plan = socketcand_plan(tmp_path / "plan.yaml", emu.can_port, "katana-old-convention")
        out = tmp_path / "read.yaml"
        read = run_katanad("params", "read", "--plan", str(plan), "--out", str(out), timeout=60)
    assert read.returncode == 1 and read.stdout == "", read.stdout + read.stderr
    (line,) = read.stderr.splitlines()
    assert line.startswith(
        "katanad params: nodes 1-6: hold a model stored under katanad's old joint convention "
        "(model convention 0x2104: 1 on nodes 1-6; the arm's own is 2): "
    ), line
    assert all(why in line for why in WHY), line
    assert not out.exists()
    written = json.loads((state / "katana-nvm.json").read_text(encoding="utf-8"))
    assert written == memory  # nothing was stored over it


def test_a_never_written_arm_from_before_the_object_reads_and_a_write_marks_every_node(
    tmp_path: Path,
) -> None:
    """The factory's model (stamp 0) is the same under either convention: it reads, and the
    first write stores the arm's convention in every node, with the records, for good."""
    _old_memory(tmp_path, 0)
    channel = f"katanad-convention-{uuid.uuid4().hex}"
    with ArmEmulator(channel, TruthPhysics(), speed=0, state_dir=tmp_path):
        with _driver(_virtual(channel)) as driver:
            assert driver.records is not None and set(driver.records.stamps.values()) == {0}
            assert _conventions(channel) == dict.fromkeys(co.ALL_NODES, OLD_CONVENTION)
            with sdo_downloads(channel) as sent:
                written = driver.write_model(CALIBRATED, 7, stamp=STAMP)
        assert _conventions(channel) == dict.fromkeys(co.ALL_NODES, ARM_CONVENTION)
    _never_old_on_the_way(sent, (0, OLD_CONVENTION))
    memory = json.loads((tmp_path / "katana-nvm.json").read_text(encoding="utf-8"))
    key = memory_key(co.MODEL_CONVENTION, 0)
    assert {memory[str(n)][key] for n in co.ALL_NODES} == {ARM_CONVENTION}
    with (
        ArmEmulator(channel, TruthPhysics(), speed=0, state_dir=tmp_path),
        _driver(_virtual(channel)) as driver,
    ):
        assert driver.records == written  # power-cycled: the same model, readable


def test_a_write_stopped_half_way_puts_the_old_convention_back_with_the_records(rig: Rig) -> None:
    calls = 0

    def stop_before_node_4() -> bool:  # asked before each node
        nonlocal calls
        calls += 1
        return calls == 4

    with _driver(rig.bus) as driver:
        before = driver.records
        with sdo_downloads(rig.channel) as sent, pytest.raises(ParameterWriteError) as info:
            driver.write_model(CALIBRATED, 7, stamp=STAMP, should_stop=stop_before_node_4)
        assert info.value.outcome.unchanged and info.value.outcome.rolled_back == (1, 2, 3)
        assert _conventions(rig.channel) == dict.fromkeys(co.ALL_NODES, OLD_CONVENTION)
        assert driver.read_model() == before
    _never_old_on_the_way(sent, (0, OLD_CONVENTION))
    assert [(i, v) for n, i, _, v in sent if n == 1 and i == co.MODEL_CONVENTION] == [
        (co.MODEL_CONVENTION, ARM_CONVENTION),  # the write's, before the writing stamp ...
        (co.MODEL_CONVENTION, OLD_CONVENTION),  # ... the rollback's, after the old stamp
    ]
    assert (1, co.CALIBRATION_STAMP, 0, WRITING_STAMP) in sent


def test_a_node_without_the_convention_object_is_refused_holding_a_model_and_takes_none(
    tmp_path: Path,
) -> None:
    """Firmware from before 0x2104 answers it with SDO abort 0x06020000: a model it holds is
    refused on read, naming the node, and a write is refused before any download."""
    channel = f"katanad-convention-{uuid.uuid4().hex}"
    written = tmp_path / "written"
    with (
        ArmEmulator(channel, TruthPhysics(), speed=0, state_dir=written),
        _driver(_virtual(channel)) as driver,
    ):
        driver.write_model(CALIBRATED, 7, stamp=STAMP)
    with (
        ArmEmulator(channel, TruthPhysics(), speed=0, state_dir=written, without_convention={3}),
        pytest.raises(ModelConventionError) as refused,
    ):
        _driver(_virtual(channel)).open()
    assert refused.value.nodes == (3,) and refused.value.node == 3
    message = str(refused.value)
    assert message.startswith(
        "node 3: holds a model stored under katanad's old joint convention (model convention "
        "0x2104: absent on node 3 (firmware from before it); the arm's own is 2): "
    ), message
    assert all(why in message for why in WHY), message

    with (
        ArmEmulator(
            channel,
            TruthPhysics(),
            speed=0,
            state_dir=tmp_path / "fresh",
            without_convention={3, 6},
        ),
        _driver(_virtual(channel)) as driver,  # the factory's model: read under either
    ):
        with sdo_downloads(channel) as sent, pytest.raises(ParameterWriteError) as info:
            driver.write_model(CALIBRATED, 7, stamp=STAMP)
        assert sent == []
        assert info.value.outcome.unchanged and "nothing was written" in str(info.value)
        assert "nodes 3, 6 have no model-convention object 0x2104" in str(info.value)
        assert set(driver.read_model().stamps.values()) == {0}
