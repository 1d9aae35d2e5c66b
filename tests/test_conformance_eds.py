"""The EDS files against CiA 306 as public tools read it (eds-utils' ``eds-validate``, objdictgen,
canopen-monitor's EDS parser), plus the CiA 301/402 facts no tool checks: PDO counts, the device
profile, EMCY's COB-ID and the supported drive modes, the last two against the emulator itself.

Each tool also gets the defect the files used to have, so a tool that stopped looking would fail
here rather than pass silently."""

from __future__ import annotations

import subprocess
import sys
import threading
import uuid
from pathlib import Path

import can
import canopen
import pytest
from canopen.objectdictionary import ODArray, ODRecord, ODVariable
from canopen_monitor.parse.eds import load_eds_file

from katanad.arm.canopen_arm import CanopenArm
from katanad.drivers.emulator.arm import ArmEmulator
from katanad.drivers.katana import cia402 as co
from katanad.drivers.katana.config import ArmSettings, BusConfig
from katanad.drivers.katana.errors import FollowingError
from katanad.emulation.physics import TruthPhysics
from katanad.protocols.katana450 import GRIPPER_EDS, JOINT_EDS

BIN = Path(sys.executable).parent
EDS_FILES = pytest.mark.parametrize("path", [JOINT_EDS, GRIPPER_EDS], ids=["joint", "gripper"])
CIA402 = 402
#: CiA 402 0x6502: bit (mode - 1) set for each mode of operation 1..10 the drive supports.
DRIVE_MODES = range(1, 11)


def run(*args: str | Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [str(a) for a in args], capture_output=True, text=True, timeout=60, check=False
    )


def entries(od: canopen.ObjectDictionary) -> dict[int, set[int]]:
    """index -> subindices, as canopen (the stack the driver and the emulator use) reads them."""
    found: dict[int, set[int]] = {}
    for index, obj in od.items():
        if isinstance(obj, ODVariable):
            found[int(index)] = {0}
        else:
            assert isinstance(obj, ODRecord | ODArray)
            found[int(index)] = {int(sub) for sub in obj.subindices}
    return found


def broken_copy(path: Path, tmp_path: Path) -> Path:
    """``path`` as it was before issue 16: comment lines above ``[FileInfo]``, no ModifiedBy."""
    text = path.read_text(encoding="utf-8").replace("ModifiedBy=katanad\n", "")
    copy = tmp_path / path.name
    copy.write_text(f"; {path.name}\n{text}", encoding="utf-8")
    return copy


# -- the tools ---------------------------------------------------------------------------------


@EDS_FILES
def test_eds_validate_passes(path: Path, tmp_path: Path) -> None:
    done = run(BIN / "eds-validate", path)
    assert (done.returncode, done.stdout, done.stderr) == (0, "", "")
    broken = run(BIN / "eds-validate", broken_copy(path, tmp_path))
    assert broken.returncode == 1
    assert "ModifiedBy was missing from [FileInfo]" in broken.stderr


@EDS_FILES
def test_objdictgen_parses_validates_and_writes_the_same_dictionary_back(
    path: Path, tmp_path: Path
) -> None:
    listed = run(BIN / "odg", "list", path)
    assert listed.returncode == 0, listed.stdout + listed.stderr
    assert "0x1018" in listed.stdout
    # Written back as EDS by objdictgen and compared by it: nothing was lost or reinterpreted.
    written = tmp_path / "written.eds"
    converted = run(BIN / "odg", "convert", path, written)
    assert converted.returncode == 0, converted.stdout + converted.stderr
    diff = run(BIN / "odg", "diff", path, written)
    assert diff.returncode == 0, diff.stdout + diff.stderr
    broken = run(BIN / "odg", "list", broken_copy(path, tmp_path))
    assert broken.returncode != 0
    assert "Expecting value: line 1 column 1" in broken.stdout + broken.stderr


@EDS_FILES
def test_canopen_monitor_reads_every_object_canopen_reads(path: Path, tmp_path: Path) -> None:
    parsed = load_eds_file(str(path))
    seen = {
        int(index, 16): (set(obj.sub_indices) if obj.sub_indices else {0})
        for index, obj in parsed.indices.items()
    }
    assert seen == entries(canopen.import_od(str(path), 1))
    info = parsed.file_info
    assert (info.created_by, info.modified_by) == ("katanad", "katanad")
    assert info.creation_date <= info.modification_date
    with pytest.raises(ValueError, match="not enough values to unpack"):
        load_eds_file(str(broken_copy(path, tmp_path)))


# -- what CiA 301/402 require that the tools do not check --------------------------------------


@EDS_FILES
def test_pdo_counts_match_the_pdos_defined(path: Path) -> None:
    od = canopen.import_od(str(path), 1)
    indices = set(entries(od))
    for count, communication, mapping in (
        (od.device_information.nr_of_RXPDO, 0x1400, 0x1600),
        (od.device_information.nr_of_TXPDO, 0x1800, 0x1A00),
    ):
        defined = {i - communication for i in indices if communication <= i < communication + 512}
        assert defined == set(range(count))
        assert {i - mapping for i in indices if mapping <= i < mapping + 512} == defined


@EDS_FILES
def test_device_type_names_a_profile_only_with_its_objects(path: Path) -> None:
    od = canopen.import_od(str(path), 1)
    profile = od[0x1000].default & 0xFFFF
    profile_objects = [i for i in entries(od) if 0x6000 <= i <= 0x9FFF]
    if path == JOINT_EDS:
        assert od[0x1000].default == 0x00020192  # CiA 402, servo drive
        assert 0x6502 in profile_objects
    else:
        assert (profile, profile_objects) == (0, [])


@EDS_FILES
def test_emcy_cob_id_is_declared_per_node(path: Path) -> None:
    for node_id in co.ALL_NODES:
        od = canopen.import_od(str(path), node_id)
        assert (od[0x1014].default, od[0x1014].access_type) == (0x80 + node_id, "const")


# -- the same facts on the emulated bus --------------------------------------------------------


def _remote(channel: str, node_id: int) -> tuple[canopen.Network, canopen.RemoteNode]:
    network = canopen.Network(can.Bus(interface="virtual", channel=channel))
    network.NOTIFIER_CYCLE = 0.05
    node = canopen.RemoteNode(node_id, str(JOINT_EDS if node_id <= 5 else GRIPPER_EDS))
    network.add_node(node)
    network.connect()
    return network, node


def test_supported_drive_modes_are_the_modes_the_drive_accepts(tmp_path: Path) -> None:
    channel = f"katanad-test-modes-{uuid.uuid4().hex}"
    with ArmEmulator(channel, TruthPhysics(), speed=0, state_dir=tmp_path):
        network, node = _remote(channel, 2)
        try:
            supported = node.sdo[0x6502].raw
            accepted = set()
            for mode in DRIVE_MODES:
                try:
                    node.sdo[co.MODE].raw = mode
                except canopen.SdoAbortedError:
                    continue
                accepted.add(mode)
            assert {m for m in DRIVE_MODES if supported >> (m - 1) & 1} == accepted
            assert accepted == {co.MODE_PROFILE_POSITION, co.MODE_HOMING}
        finally:
            network.disconnect()


def test_emcy_arrives_on_the_cob_id_the_node_declares(tmp_path: Path) -> None:
    channel = f"katanad-test-emcy-{uuid.uuid4().hex}"
    emcy: list[can.Message] = []
    got = threading.Event()

    def on_frame(message: can.Message) -> None:
        if 0x81 <= message.arbitration_id <= 0xFF and message.dlc == 8:
            emcy.append(message)
            got.set()

    with ArmEmulator(channel, TruthPhysics(), speed=0, state_dir=tmp_path) as emulator:
        network, node = _remote(channel, 3)
        try:
            declared = node.sdo[0x1014].raw
        finally:
            network.disconnect()
        listener = can.Bus(interface="virtual", channel=channel)
        notifier = can.Notifier(listener, [on_frame], timeout=0.05)
        arm = CanopenArm(BusConfig("virtual", channel), ArmSettings(boot_timeout_s=3.0))
        try:
            arm.open()
            arm.enable()
            arm.home()
            emulator.force_following_error(3)
            with pytest.raises(FollowingError):
                arm.move_to([10.0, 20.0, -30.0, 10.0, 5.0])
            assert got.wait(2.0)
        finally:
            arm.close()
            notifier.stop()
            listener.shutdown()
    assert declared == 0x83
    assert [(m.arbitration_id, int.from_bytes(m.data[:2], "little")) for m in emcy] == [
        (declared, co.EMCY_FOLLOWING_ERROR)
    ]
