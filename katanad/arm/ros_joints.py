"""The joint values ROS users see: ``katana_driver``'s convention, and how it relates to
katanad's model angles.

The ROS ``katana_driver`` publishes, for the same encoder counts, KNI's angle (from the arm's
configuration, ``angleOffset - (enc - encoderOffset) * 2 pi / (encodersPerCycle *
rotationDirection)``) minus pi, for every motor but the second, which it publishes unchanged.
katanad's model angle of the same counts is ``sign * KNI angle + zero`` (the arm's joint convention,
``katanad.arm.coding``), KNI's angle counted from the angleOffsets katanad first found
(``katanad.arm.kni_store``), not from the zero errors a write-back put into the configuration.
So ``model = sign * ros + offset``, one sign and one constant per joint: q1..q3 = ros1..ros3 and
q4 = -90 - ros4, q5 = -90 - ros5 on a configuration katanad never wrote.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

import katanad
from katanad.arm.coding import KNI_SIGN, KNI_ZERO_DEG
from katanad.arm.interface import Arm
from katanad.arm.kni_arm import JointMapping, KniArm
from katanad.arm.kni_store import KniStore
from katanad.drivers.kni.config_file import KniConfig, parse_config
from katanad.interchange.urdf import TARGET_LINK, JointConvention, urdf_text
from katanad.kinematics.model import FloatArray
from katanad.protocols.katana450 import KNI_CONFIG

#: Motors whose ROS joint value is KNI's angle minus pi (the second motor's is KNI's angle).
_MINUS_PI = np.array([True, False, True, True, True])


def ros_joints(config: KniConfig, base_angle_offsets_deg: FloatArray) -> JointConvention:
    """The convention of an arm with configuration ``config``, whose model angles katanad counts
    from ``base_angle_offsets_deg`` (the model file's; the configuration's own when katanad never
    wrote it); the joints' limits are the arm's encoder ranges, as KNI has them."""
    file_offsets = np.array(config.angle_offsets_deg)
    minus = np.where(_MINUS_PI, 180.0, 0.0)
    # model = sign * (kni - (file - base)) + zero; ros = kni - minus
    #   =>  model = sign * ros + sign * (minus - (file - base)) + zero
    offset = KNI_SIGN * (minus - (file_offsets - base_angle_offsets_deg)) + KNI_ZERO_DEG
    limits = JointMapping.of(config, base_angle_offsets_deg).limits_deg(config)
    ends = (limits - offset[:, None]) / KNI_SIGN[:, None]  # the same range, as ROS values
    return JointConvention(
        KNI_SIGN, offset, np.radians(ends.min(axis=1)), np.radians(ends.max(axis=1))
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
        f"Written by katanad {katanad.__version__}: katana_description's links, frames, meshes "
        "and inertials (uos/katana_driver), the joint origins from the calibration.",
        "Joint values as the ROS katana_driver publishes them for the configuration "
        + (str(config.resolve()) if config else "of a stock Katana 450")
        + ": load it as robot_description.",
        f"{TARGET_LINK}: the tool point the calibration measured.",
        "Geometric model only: the joint compliance and backlash a katanad calibration may "
        "identify have no place in a URDF and are not in it.",
    )
    return urdf_text(params, joints, header)
