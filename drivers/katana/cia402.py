"""The CiA 301/402 objects, commands and status bits the Katana 450 bus uses (one place for both
the driver and the emulator, so the two cannot drift apart)."""

from __future__ import annotations

from enum import IntEnum

from canopen.profiles.p402 import State402

JOINT_NODES: tuple[int, ...] = (1, 2, 3, 4, 5)
GRIPPER_NODE = 6
ALL_NODES: tuple[int, ...] = (*JOINT_NODES, GRIPPER_NODE)

# CiA 301 communication objects.
STORE_PARAMETERS = 0x1010
HEARTBEAT_TIME = 0x1017
IDENTITY = 0x1018
SAVE_SIGNATURE = 0x65766173  # "save" as a little-endian UNSIGNED32, CiA 301 section 7.5.2.13

# Vendor objects: the arm's stored kinematic model.
ENCODER_REFERENCED = 0x2000
LINK_PARAMETERS = 0x2100
CALIBRATION_STAMP = 0x2101
CALIBRATION_ID = 0x2102
#: Joint nodes only: sub 1 compliance (deg per N·m of gravity torque), sub 2 backlash (deg of full
#: play), REAL32. Firmware from before it has no such object (SDO abort 0x06020000).
JOINT_EFFECTS = 0x2103
#: Every node, UNSIGNED8: the joint convention its stored model (0x2100, 0x2103) is counted in.
#: 2 the arm's own (Neuronics' modified-DH joint angles), what the driver writes; 1, the default,
#: katanad's earlier one (KNI's angle plus a per-joint shift), which a model stored before the
#: object existed is counted in. Firmware from before it has no such object (SDO abort
#: 0x06020000).
MODEL_CONVENTION = 0x2104

# CiA 402 drive objects.
CONTROLWORD = 0x6040
STATUSWORD = 0x6041
MODE = 0x6060
MODE_DISPLAY = 0x6061
POSITION_ACTUAL = 0x6064
FOLLOWING_ERROR_WINDOW = 0x6065
POSITION_WINDOW = 0x6067
TARGET_POSITION = 0x607A
SOFTWARE_LIMITS = 0x607D
PROFILE_VELOCITY = 0x6081
PROFILE_ACCELERATION = 0x6083
PROFILE_DECELERATION = 0x6084
QUICK_STOP_DECELERATION = 0x6085
HOMING_METHOD = 0x6098

MODE_PROFILE_POSITION = 1
MODE_HOMING = 6
HOMING_MECHANICAL_STOP = -1  # vendor method: KNI's calibration against the mechanical stop

#: EMCY error code of a following error (CiA 402).
EMCY_FOLLOWING_ERROR = 0x8611


class Control(IntEnum):
    """Controlword values the driver sends (CiA 402 device control commands)."""

    SHUTDOWN = State402.CW_SHUTDOWN
    SWITCH_ON = State402.CW_SWITCH_ON  # also "disable operation" from OPERATION ENABLED
    ENABLE_OPERATION = State402.CW_OPERATION_ENABLED
    QUICK_STOP = 0x000B  # bit 2 clear; bits 0, 1, 3 kept as a drive in operation has them
    FAULT_RESET = State402.CW_SWITCH_ON_DISABLED  # bit 7 (canopen names it by its target state)
    NEW_SET_POINT = 0x0010  # bit 4: start a move (profile position) or homing, on its rising edge
    CHANGE_IMMEDIATELY = 0x0020  # bit 5


class Status(IntEnum):
    """Statusword bits."""

    READY_TO_SWITCH_ON = 1 << 0
    SWITCHED_ON = 1 << 1
    OPERATION_ENABLED = 1 << 2
    FAULT = 1 << 3
    VOLTAGE_ENABLED = 1 << 4
    QUICK_STOP = 1 << 5  # set while quick stop is NOT active
    SWITCH_ON_DISABLED = 1 << 6
    REMOTE = 1 << 9
    TARGET_REACHED = 1 << 10
    INTERNAL_LIMIT = 1 << 11
    SET_POINT_ACK = 1 << 12  # in homing mode: homing attained
    FOLLOWING_ERROR = 1 << 13  # in homing mode: homing error


#: The statusword state bits (CiA 402) of the drive states, as canopen's State402 masks them.
SWITCH_ON_DISABLED_STATE = State402.SW_MASK["SWITCH ON DISABLED"][1]
READY_TO_SWITCH_ON_STATE = State402.SW_MASK["READY TO SWITCH ON"][1]
SWITCHED_ON_STATE = State402.SW_MASK["SWITCHED ON"][1]
OPERATION_ENABLED_STATE = State402.SW_MASK["OPERATION ENABLED"][1]
QUICK_STOP_ACTIVE_STATE = State402.SW_MASK["QUICK STOP ACTIVE"][1]
FAULT_STATE = State402.SW_MASK["FAULT"][1]
