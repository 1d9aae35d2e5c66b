"""The Katana 450 6M90A as the ROS community describes it: katana_description's published chain.

Numbers from uos/katana_driver, ``katana_description/urdf/katana_450_6m90a.urdf.xacro`` (its
values "from the katana manual", inertials "calculated from the meshes using MeshLab", joint
limits from KNI's encoder ranges of a stock arm). Published numbers are facts; the file itself
(GPL) is not copied: katanad's URDF export (``katanad.interchange.urdf``) is written from these
values and names the meshes by their ``package://`` URIs, so RViz and MoveIt show the arm with
katana_description's own meshes. Lengths in mm, angles in rad, masses in kg, inertia in kg m^2.

Its joint values are the ROS katana_driver's (``katanad.arm.ros_joints``): for the same encoder
counts as katanad's model angles q, q1..q3 = ros1..ros3, q4 = -90 deg - ros4, q5 = -90 deg - ros5;
its root ``katana_base_link`` lies 201.5 mm below the model's base frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

Vector3 = tuple[float, float, float]

#: The model angles of katana_description's joint values on an arm katanad never wrote:
#: ``q = ROS_SIGN * value + ROS_OFFSET_DEG`` (degrees).
ROS_SIGN: tuple[float, ...] = (1.0, 1.0, 1.0, -1.0, -1.0)
ROS_OFFSET_DEG: tuple[float, ...] = (0.0, 0.0, 0.0, -90.0, -90.0)

#: Where the mesh files live, as ROS resolves them.
MESHES = "package://katana_description/meshes/katana"


@dataclass(frozen=True)
class Origin:
    """A fixed transform as URDF writes it: translation (mm), then fixed-axis rpy (rad)."""

    xyz_mm: Vector3 = (0.0, 0.0, 0.0)
    rpy: Vector3 = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Inertial:
    """A link's mass (kg), centre of mass (m, in the link's frame) and inertia about it (kg m^2:
    ixx, ixy, ixz, iyy, iyz, izz)."""

    mass_kg: float
    com_m: Vector3
    inertia: tuple[float, float, float, float, float, float]


@dataclass(frozen=True)
class Link:
    """A link: its mesh (visual, and the convex one for collision) hung at ``visual`` in its
    frame, and its inertial."""

    name: str
    mesh: str
    visual: Origin
    inertial: Inertial

    @property
    def visual_uri(self) -> str:
        return f"{MESHES}/{self.mesh}.stl"

    @property
    def collision_uri(self) -> str:
        return f"{MESHES}/convex/{self.mesh}_convex.stl"


@dataclass(frozen=True)
class Joint:
    """A joint: parent and child links, its origin in the parent's frame, axis z; a revolute one
    with its published limits (rad), velocity (rad/s) and effort (N m)."""

    name: str
    parent: str
    child: str
    origin: Origin
    lower: float = 0.0
    upper: float = 0.0
    velocity: float = 0.0
    effort: float = 0.0
    revolute: bool = True


_PI = math.pi
BASE_HEIGHT_MM = 201.5

BASE = Link(
    "katana_base_link",
    "katana_base_link",
    Origin(),
    Inertial(
        1.4047990875,
        (-0.000327, 0.000908, 0.058457),
        (0.003000703, 0.000000864, -0.000011312, 0.002974822, 0.000036294, 0.001434739),
    ),
)

#: The five arm links, joint 1's to joint 5's (the wrist roll).
ARM_LINKS: tuple[Link, ...] = (
    Link(
        "katana_motor1_pan_link",
        "katana_motor1_pan_link",
        Origin((0.0, 0.0, -BASE_HEIGHT_MM)),
        Inertial(
            0.74793301875,
            (-0.000410, -0.001285, -0.016774),
            (0.001737241, 0.000000421, 0.000000650, 0.000998782, 0.000016114, 0.001349170),
        ),
    ),
    Link(
        "katana_motor2_lift_link",
        "katana_motor2_lift_link",
        Origin(rpy=(-_PI / 2, 0.0, 0.0)),
        Inertial(
            0.80174941875,
            (0.092420, 0.005283, 0.000172),
            (0.000478252, 0.000081166, 0.000003961, 0.004314636, 0.000000332, 0.004625444),
        ),
    ),
    Link(
        "katana_motor3_lift_link",
        "katana_motor3_lift_link",
        Origin(rpy=(-_PI / 2, 0.0, 0.0)),
        Inertial(
            0.79241664375,
            (0.058036, 0.008963, -0.000187),
            (0.001156089, 0.000112877, -0.000004398, 0.002305646, -0.000000036, 0.003128648),
        ),
    ),
    Link(
        "katana_motor4_lift_link",
        "katana_motor4_lift_link",
        Origin(rpy=(_PI / 2, 0.0, 0.0)),
        Inertial(
            0.69149323125,
            (0.050401, 0.005807, 0.000000),
            (0.000765999, 0.000045260, -0.000001210, 0.001504115, 0.000000147, 0.001887277),
        ),
    ),
    Link(
        "katana_motor5_wrist_roll_link",
        "katana_motor5_wrist_roll_link",
        Origin(rpy=(0.0, _PI / 2, 0.0)),
        Inertial(
            0.25622555625,
            (-0.003140899, 0.000013920, 0.001680144),
            (0.000120481, 0.000000015, -0.000001089, 0.000132130, -0.000000124, 0.000093522),
        ),
    ),
)

#: The five arm joints, each child the arm link of the same index.
ARM_JOINTS: tuple[Joint, ...] = (
    Joint(
        "katana_motor1_pan_joint",
        "katana_base_link",
        "katana_motor1_pan_link",
        Origin((0.0, 0.0, BASE_HEIGHT_MM)),
        -3.025528,
        2.891097,
        2.208932,
        1.5,
    ),
    Joint(
        "katana_motor2_lift_joint",
        "katana_motor1_pan_link",
        "katana_motor2_lift_link",
        Origin(rpy=(_PI / 2, 0.0, 0.0)),
        -0.135228,
        2.168572,
        1.190799,
        0.6,
    ),
    Joint(
        "katana_motor3_lift_joint",
        "katana_motor2_lift_link",
        "katana_motor3_lift_link",
        Origin((190.0, 0.0, 0.0)),
        -2.221804,
        2.054223,
        # katana_description: "the measured velocity limit of this motor is exactly half of
        # what vel_enc2rad(180) says".
        1.190799,
        0.25,
    ),
    Joint(
        "katana_motor4_lift_joint",
        "katana_motor3_lift_link",
        "katana_motor4_lift_link",
        Origin((139.0, 0.0, 0.0), (_PI, 0.0, 0.0)),
        -2.033309,
        1.876133,
        2.208932,
        0.1,
    ),
    Joint(
        "katana_motor5_wrist_roll_joint",
        "katana_motor4_lift_link",
        "katana_motor5_wrist_roll_link",
        Origin((147.3, 0.0, 0.0), (_PI / 2, 0.0, -_PI / 2)),
        -2.993240,
        2.870985,
        2.208932,
        0.01,
    ),
)

WRIST = ARM_LINKS[-1].name
GRIPPER = Link(
    "katana_gripper_link",
    "katana_gripper_link",
    Origin(rpy=(0.0, _PI, 0.0)),
    Inertial(
        0.0552136183596,
        (-0.014379, 0.0, 0.000006),
        (0.000011468, 0.0, 0.000000007, 0.000013830, 0.0, 0.000011290),
    ),
)
_FINGER = Inertial(
    0.0251722230462,
    (0.034 - 0.032216, 0.025167, -0.001603),
    (0.000005990, 0.000008473, 0.000001448, 0.000019757, -0.000000996, 0.000023588),
)
#: The two fingers: each a link on a revolute joint 34 mm along the gripper link, the left one's
#: frame turned by pi about x.
FINGERS: tuple[tuple[Joint, Link], ...] = tuple(
    (
        Joint(
            f"katana_{side}_finger_joint",
            GRIPPER.name,
            f"katana_{side}_finger_link",
            Origin((34.0, 0.0, 0.0), (turn, 0.0, 0.0)),
            -0.44,
            0.30,
            0.718834,
            0.5,
        ),
        Link(
            f"katana_{side}_finger_link",
            f"katana_gripper_{side}_finger",
            Origin(rpy=(0.0, _PI, 0.0)),
            _FINGER,
        ),
    )
    for side, turn in (("r", 0.0), ("l", _PI))
)
GRIPPER_JOINT = Joint(
    "katana_gripper_joint", WRIST, GRIPPER.name, Origin((32.3, 0.0, 0.0)), revolute=False
)
#: The gripper's tool frame (the point KNI's and MoveIt's IK use for the gripper), 110 mm out
#: along the wrist roll link's x, its z along that axis.
TOOL_FRAME = "katana_gripper_tool_frame"
TOOL_FRAME_JOINT = Joint(
    "katana_gripper_tool_frame_joint",
    WRIST,
    TOOL_FRAME,
    Origin((110.0, 0.0, 0.0), (0.0, _PI / 2, 0.0)),
    revolute=False,
)
#: Every link with a mesh, in the URDF's order, and the mesh files they name (visual, convex).
MESHED_LINKS: tuple[Link, ...] = (BASE, *ARM_LINKS, GRIPPER, *(link for _, link in FINGERS))
MESH_URIS: tuple[str, ...] = tuple(
    uri for link in MESHED_LINKS for uri in (link.visual_uri, link.collision_uri)
)


def published(name: str) -> Inertial:
    """The published inertial of the link ``name``."""
    for link in (BASE, *ARM_LINKS, GRIPPER, *(finger for _, finger in FINGERS)):
        if link.name == name:
            return link.inertial
    raise KeyError(name)
