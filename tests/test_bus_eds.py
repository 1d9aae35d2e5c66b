"""The EDS files load with canopen and hold every object the driver and the emulator use."""

from __future__ import annotations

import canopen
import pytest
from canopen.objectdictionary import (
    INTEGER8,
    INTEGER32,
    REAL32,
    UNSIGNED8,
    UNSIGNED16,
    UNSIGNED32,
    ODRecord,
    ODVariable,
)

from katanad.drivers.katana import cia402 as co
from katanad.protocols.katana450 import GRIPPER_EDS, JOINT_EDS, eds_for_node

COMMON = {
    (0x1000, 0): (UNSIGNED32, "ro"),
    (0x1001, 0): (UNSIGNED8, "ro"),
    (0x1005, 0): (UNSIGNED32, "rw"),
    (co.STORE_PARAMETERS, 1): (UNSIGNED32, "rw"),
    (co.HEARTBEAT_TIME, 0): (UNSIGNED16, "rw"),
    **{(co.IDENTITY, s): (UNSIGNED32, "ro") for s in (1, 2, 3, 4)},
    **{(co.LINK_PARAMETERS, s): (REAL32, "rw") for s in range(1, 6)},
    (co.CALIBRATION_STAMP, 0): (UNSIGNED32, "rw"),
    (co.CALIBRATION_ID, 0): (UNSIGNED32, "rw"),
    (co.MODEL_CONVENTION, 0): (UNSIGNED8, "rw"),
}
DRIVE = {
    (co.ENCODER_REFERENCED, 0): (UNSIGNED8, "ro"),
    (co.CONTROLWORD, 0): (UNSIGNED16, "rw"),
    (co.STATUSWORD, 0): (UNSIGNED16, "ro"),
    (co.MODE, 0): (INTEGER8, "rw"),
    (co.MODE_DISPLAY, 0): (INTEGER8, "ro"),
    (co.POSITION_ACTUAL, 0): (INTEGER32, "ro"),
    (co.FOLLOWING_ERROR_WINDOW, 0): (UNSIGNED32, "rw"),
    (co.POSITION_WINDOW, 0): (UNSIGNED32, "rw"),
    (co.TARGET_POSITION, 0): (INTEGER32, "rw"),
    (co.SOFTWARE_LIMITS, 1): (INTEGER32, "rw"),
    (co.SOFTWARE_LIMITS, 2): (INTEGER32, "rw"),
    (co.PROFILE_VELOCITY, 0): (UNSIGNED32, "rw"),
    (co.PROFILE_ACCELERATION, 0): (UNSIGNED32, "rw"),
    (co.PROFILE_DECELERATION, 0): (UNSIGNED32, "rw"),
    (co.QUICK_STOP_DECELERATION, 0): (UNSIGNED32, "rw"),
    (co.HOMING_METHOD, 0): (INTEGER8, "rw"),
    (co.JOINT_EFFECTS, 0): (UNSIGNED8, "ro"),
    (co.JOINT_EFFECTS, 1): (REAL32, "rw"),
    (co.JOINT_EFFECTS, 2): (REAL32, "rw"),
}


def _variable(od: canopen.ObjectDictionary, index: int, sub: int) -> ODVariable:
    obj = od[index]
    var = obj if isinstance(obj, ODVariable) else obj[sub]
    assert isinstance(var, ODVariable)
    return var


@pytest.mark.parametrize(
    ("path", "expected"), [(JOINT_EDS, {**COMMON, **DRIVE}), (GRIPPER_EDS, COMMON)]
)
def test_eds_has_every_object_with_its_type_and_access(path: object, expected: dict) -> None:
    od = canopen.import_od(str(path), 3)
    for (index, sub), (data_type, access) in expected.items():
        var = _variable(od, index, sub)
        assert (var.data_type, var.access_type) == (data_type, access), f"0x{index:04X}:{sub}"


def test_the_joints_declare_their_joint_effects_record_and_the_gripper_none() -> None:
    od = canopen.import_od(str(JOINT_EDS), 2)
    effects = od[co.JOINT_EFFECTS]
    assert isinstance(effects, ODRecord) and effects.name == "Joint effects"
    assert sorted(effects.subindices) == [0, 1, 2]
    assert effects[0].default == 2  # highest sub-index
    assert [effects[s].name for s in (1, 2)] == ["compliance (deg/Nm)", "backlash (deg)"]
    assert [(effects[s].default, effects[s].pdo_mappable) for s in (1, 2)] == [(0.0, False)] * 2
    assert co.JOINT_EFFECTS not in canopen.import_od(str(GRIPPER_EDS), 6)


@pytest.mark.parametrize("path", [JOINT_EDS, GRIPPER_EDS], ids=["joint", "gripper"])
def test_every_node_declares_its_model_convention_defaulting_to_the_old_one(path: object) -> None:
    """A node whose memory predates 0x2104 comes up with the default: 1, katanad's old joint
    convention, never the arm's own (2) that only a write sets."""
    convention = canopen.import_od(str(path), 1)[co.MODEL_CONVENTION]
    assert isinstance(convention, ODVariable) and convention.name == "Model convention"
    assert (convention.default, convention.pdo_mappable) == (1, False)


def test_joint_pdos_map_position_and_status_on_sync() -> None:
    od = canopen.import_od(str(JOINT_EDS), 4)
    assert _variable(od, 0x1800, 1).default == 0x184  # $NODEID + 0x180
    assert _variable(od, 0x1800, 2).default == 1  # every SYNC
    assert [_variable(od, 0x1A00, s).default for s in (1, 2)] == [0x60640020, 0x60410010]
    assert _variable(od, 0x1400, 1).default == 0x204
    assert _variable(od, 0x1400, 2).default == 1  # applied on the next SYNC
    assert [_variable(od, 0x1600, s).default for s in (1, 2)] == [0x607A0020, 0x60400010]
    # The motion profile travels in RPDOs 2 and 3, synchronous too, so a move costs no SDOs.
    assert [_variable(od, index, 1).default for index in (0x1401, 0x1402)] == [0x304, 0x404]
    assert [_variable(od, index, 2).default for index in (0x1401, 0x1402)] == [1, 1]
    assert [_variable(od, 0x1601, s).default for s in (1, 2)] == [0x60810020, 0x60830020]
    assert _variable(od, 0x1602, 1).default == 0x60840020


def test_each_node_has_its_file() -> None:
    assert [eds_for_node(n) for n in co.ALL_NODES] == [JOINT_EDS] * 5 + [GRIPPER_EDS]
    with pytest.raises(ValueError, match="nodes 1-6"):
        eds_for_node(7)
