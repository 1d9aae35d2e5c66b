"""The joint values ROS users see: ``katana_driver``'s convention, and how it relates to
katanad's model angles.

The ROS ``katana_driver`` publishes, for the same encoder counts, KNI's angle (from the arm's
configuration, ``angleOffset - (enc - encoderOffset) * 2 pi / (encodersPerCycle *
rotationDirection)``) minus pi, for every motor but the second, which it publishes unchanged.
katanad's model angle of the same counts is KNI's angle plus a fixed per-joint shift
(``katanad.arm.coding``), less the joint zero error already written into the configuration
(``katanad.arm.kni_store``: katanad counts from the angleOffsets it first found). So a ROS joint
value and a model angle differ by one constant per joint, which a URDF folds into the joint's
origin.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

import katanad
from katanad.arm.coding import MODEL_SHIFT_DEG
from katanad.arm.interface import Arm
from katanad.arm.kni_arm import KniArm
from katanad.arm.kni_store import KniStore
from katanad.drivers.kni.config_file import KniConfig, parse_config
from katanad.drivers.kni.protocol import MAX_SPEED
from katanad.interchange.urdf import TARGET_LINK, JointConvention, urdf_text
from katanad.kinematics.model import FloatArray
from katanad.protocols.katana450 import KNI_CONFIG

#: Motors whose ROS joint value is KNI's angle minus pi (the second motor's is KNI's angle).
_MINUS_PI = np.array([True, False, True, True, True])


def ros_joints(config: KniConfig, base_angle_offsets_deg: FloatArray) -> JointConvention:
    """The convention of an arm with configuration ``config``, whose model angles katanad counts
    from ``base_angle_offsets_deg`` (the model file's; the configuration's own when katanad never
    wrote it)."""
    motors = [config.motors[j] for j in range(1, 6)]
    file_offsets = np.array(config.angle_offsets_deg)
    ranges = np.array([m.angle_range_deg for m in motors])
    minus = np.where(_MINUS_PI, 180.0, 0.0)
    # model = kni + shift - (file - base); ros = kni - minus  =>  model = ros + minus + shift - ...
    offset = minus + MODEL_SHIFT_DEG - (file_offsets - base_angle_offsets_deg)
    ends = np.stack([file_offsets, file_offsets + ranges]) - minus  # KNI's range, as ROS values
    per_cycle = np.array([m.encoders_per_cycle for m in motors], dtype=float)
    return JointConvention(
        offset,
        np.radians(ends.min(axis=0)),
        np.radians(ends.max(axis=0)),
        MAX_SPEED * 100.0 * 2.0 * math.pi / per_cycle,
    )


def arm_ros_joints(config: Path | None = None) -> JointConvention:
    """The convention of the arm whose KNI configuration is ``config``, counted from the base its
    model file records (the file's own angleOffsets without one); None: the stock Katana 450's
    configuration, whose mapping the CANopen arm uses."""
    if config is None:
        stock = parse_config(KNI_CONFIG.read_bytes(), str(KNI_CONFIG))
        return ros_joints(stock, np.array(stock.angle_offsets_deg))
    files = KniStore(config).read()
    return ros_joints(files.config, files.base_angle_offsets_deg)


def kni_configuration_of(arm: Arm) -> Path | None:
    """The KNI configuration a ROS node reads for ``arm``: a KNI arm's own; None for a CANopen
    arm, whose encoder mapping is the stock Katana 450's."""
    return arm.store.config_path if isinstance(arm, KniArm) else None


def arm_urdf(params: FloatArray, source: str, config: Path | None = None) -> str:
    """The URDF of ``params`` for the arm of KNI configuration ``config`` (None: stock), its
    header naming ``source`` (the calibration it came from)."""
    joints = arm_ros_joints(config)
    header = (
        f"The Katana 450 as calibrated: {source}.",
        f"Written by katanad {katanad.__version__}; kinematic only (no meshes, no inertia).",
        "Joint values as the ROS katana_driver publishes them for the configuration "
        + (str(config.resolve()) if config else "of a stock Katana 450")
        + ": load it as robot_description.",
        f"{TARGET_LINK}: the tool point the calibration measured.",
        "Geometric model only: the joint compliance and backlash a katanad calibration may "
        "identify have no place in a URDF and are not in it.",
    )
    return urdf_text(params, joints, header)
