"""The arm's explicit life cycle: opening it powers no drive, ``enable()`` confirms OPERATION
ENABLED per drive, ``disable()`` takes them out of operation; ``katanad params`` (the real
command, in-process, over a virtual bus with the emulator) sends no frame that could enable one."""

from __future__ import annotations

import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import can
import numpy as np
import pytest
import yaml

from katanad.arm.canopen_arm import CanopenArm
from katanad.arm.coding import as_stored
from katanad.cli import main
from katanad.drivers.emulator.arm import ArmEmulator
from katanad.drivers.katana import cia402 as co
from katanad.drivers.katana.cia402 import JOINT_NODES, Control
from katanad.drivers.katana.config import BusConfig
from katanad.drivers.katana.errors import (
    BootError,
    EnableError,
    FollowingError,
    NotEnabledError,
)
from katanad.emulation.physics import TruthPhysics
from katanad.interchange.params import write_parameters
from katanad.kinematics.model import NOMINAL

if TYPE_CHECKING:
    from bus_fixtures import Rig

pytest_plugins = ("bus_fixtures",)

TARGET = np.array([35.0, 60.0, -45.0, -60.0, -90.0])
_SDO_DOWNLOAD = 0x20  # client command specifier 1 (initiate download), in bits 5-7
_CONTROLWORD_RPDO = 0x200  # RPDO 1 (target position + controlword) of node n: 0x200 + n
_ENABLE_OPERATION_BIT = 0x08


def _states(rig: Rig) -> set[str]:
    return {rig.emulator.drives[j].state for j in JOINT_NODES}


def test_opening_enables_no_drive_and_only_an_enabled_arm_moves(rig: Rig) -> None:
    unopened = CanopenArm(rig.bus)
    with pytest.raises(BootError, match=r"open\(\) first"):
        unopened.enable()
    with pytest.raises(BootError, match=r"open\(\) first"):
        unopened.model  # noqa: B018 - the property is what is tested
    arm = rig.connect(home=False, enable=False)
    assert _states(rig) == {"switch_on_disabled"}
    np.testing.assert_array_equal(arm.model.params, as_stored(NOMINAL))  # the model is readable
    arm.read_positions()  # and so are the encoders
    with pytest.raises(NotEnabledError, match="not enabled"):
        arm.home()
    assert _states(rig) == {"switch_on_disabled"}
    arm.enable()
    assert _states(rig) == {"enabled"}
    arm.home()
    arm.disable()
    assert _states(rig) == {"switched_on"}
    counts = arm.read_positions().counts
    with pytest.raises(NotEnabledError):
        arm.move_to(TARGET)
    np.testing.assert_array_equal(arm.read_positions().counts, counts)  # nothing moved
    arm.enable()
    np.testing.assert_allclose(arm.move_to(TARGET).q_deg, TARGET, atol=0.02)


def test_a_drive_that_does_not_reach_operation_enabled_is_named(rig: Rig) -> None:
    arm = rig.connect()
    rig.emulator.force_following_error(4)
    with pytest.raises(FollowingError, match="joint 4"):
        arm.move_to(TARGET)
    with pytest.raises(EnableError, match=r"joint 4 .*FAULT.*expected OPERATION ENABLED") as info:
        arm.enable()  # no fault reset: joint 4 stays in FAULT
    assert info.value.node == 4
    arm.recover()  # fault reset, then the same confirmed sequence
    assert _states(rig) == {"enabled"}


class _Recorder(can.Listener):
    """Every frame on the channel, as a bus of its own sees it."""

    def __init__(self) -> None:
        self.frames: list[can.Message] = []

    def on_message_received(self, msg: can.Message) -> None:
        self.frames.append(msg)


@pytest.fixture
def recorded(tmp_path: Path) -> Iterator[tuple[str, ArmEmulator, _Recorder]]:
    channel = f"katanad-params-{uuid.uuid4().hex}"
    recorder = _Recorder()
    with ArmEmulator(channel, TruthPhysics(), speed=0, state_dir=tmp_path / "nvm") as emulator:
        bus = can.Bus(interface="virtual", channel=channel)
        notifier = can.Notifier(bus, [recorder], timeout=0.05)
        try:
            yield channel, emulator, recorder
        finally:
            notifier.stop()
            bus.shutdown()


def _enabling(frames: list[can.Message]) -> list[str]:
    """Frames that could enable a drive: any RPDO 1 (it carries the controlword), and any SDO
    download into 0x6040 of shutdown, switch on or enable operation (bit 3)."""
    found = []
    for msg in frames:
        node = msg.arbitration_id & 0x7F
        if msg.arbitration_id - node == _CONTROLWORD_RPDO:
            found.append(f"RPDO 1 to node {node}: {msg.data.hex()}")
        elif msg.arbitration_id - node == 0x600 and msg.data[0] & 0xE0 == _SDO_DOWNLOAD:
            index = int.from_bytes(msg.data[1:3], "little")
            value = int.from_bytes(msg.data[4:6], "little")
            switching_on = (value & 0x87) in (Control.SHUTDOWN, Control.SWITCH_ON)
            if index == co.CONTROLWORD and (switching_on or value & _ENABLE_OPERATION_BIT):
                found.append(f"controlword 0x{value:04X} to node {node}")
    return found


def test_params_read_and_write_never_enable_a_drive(
    recorded: tuple[str, ArmEmulator, _Recorder],
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    channel, emulator, recorder = recorded
    monkeypatch.setenv("KATANAD_LOCK_DIR", str(tmp_path))
    plan = tmp_path / "plan.yaml"
    bus = {"kind": "can", "interface": "virtual", "channel": channel}
    plan.write_text(yaml.safe_dump({"robot": "katana-params", "bus": bus}), encoding="utf-8")
    model = tmp_path / "model.yaml"
    write_parameters(model, NOMINAL + 0.01)

    assert main(["params", "read", "--plan", str(plan)]) == 0
    assert main(["params", "write", str(model), "--plan", str(plan)]) == 0
    assert "written, read back and stored in all six nodes" in capsys.readouterr().out
    sdo_to_nodes = [m for m in recorder.frames if m.arbitration_id & ~0x7F == 0x600]
    assert len(sdo_to_nodes) > 100  # the commands did talk to the nodes: the recorder saw them
    assert _enabling(recorder.frames) == []
    assert {d.state for d in emulator.drives.values()} == {"switch_on_disabled"}
    # The detector is not blind: the campaign's way in (open, then enable) is caught by it.
    seen = len(recorder.frames)
    with CanopenArm(BusConfig("virtual", channel)) as arm:
        arm.enable()
    assert len(_enabling(recorder.frames[seen:])) == 3 * len(JOINT_NODES)
