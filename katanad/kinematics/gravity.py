"""Gravity torques on the joints of the Table 1 model, vectorised over configurations.

A light arm bends under its weight: each joint stands off its motor's angle by its compliance
times the gravity torque on it. The loads are point masses, each fixed in one link's frame
(``katanad.kinematics.forward.link_frames``: frame i is the frame after link i's transform, joint
i turning about its z axis through its origin; frame 6 is the tool frame, its origin the tool
point). The torque on joint j is that of the weights of every body beyond it, about +z_j::

    tau_j = z_j . sum_b (p_b - o_j) x (m_b g g_hat)        (p in m, tau in N*m)

It is minus the derivative of the potential energy ``V(q) = -sum_b m_b g g_hat . p_b(q)`` with
respect to q_j (in rad), so positive when gravity tends to increase q_j (q turns about +z_j, the
model's Rz(q + theta)). Sign convention of the deflection: a joint of compliance C (deg/N*m)
stands at ``q_motor + C * tau``; the arm droops, as the stretched arm's ``tau_2 < 0`` says (q2 > 0
lifts it). The model is first order: the torque is evaluated at the motor angles, the deflection
being a small angle.

Joint 1 turns about the base's vertical: with gravity along -z (the default) no weight gives it
any torque; a tilted gravity vector (an arm on a sloping mount) does.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from katanad.kinematics import katana_description as kd
from katanad.kinematics.forward import link_frames
from katanad.kinematics.model import N_JOINTS, FloatArray

#: Standard gravity, m/s^2.
STANDARD_GRAVITY = 9.80665
#: The links' frames: 1..5 the joints', 6 the tool frame.
N_FRAMES = 6

Vector3 = tuple[float, float, float]

#: How far from length 1 a stated direction of gravity may be (``[0, 0.5, -0.866]`` as typed).
DIRECTION_TOLERANCE = 1e-3
#: Gravity on an arm mounted upright: along the base's -z.
DOWN: Vector3 = (0.0, 0.0, -1.0)


def gravity_direction(values: Sequence[float] | FloatArray, what: str) -> Vector3:
    """``values`` (3,), a direction of gravity as a plan or a truth file states it, scaled to
    length 1; ValueError naming ``what`` unless its length is 1 within DIRECTION_TOLERANCE."""
    x, y, z = _vector3(values, what)
    length = float(np.linalg.norm((x, y, z)))
    if abs(length - 1.0) > DIRECTION_TOLERANCE:
        raise ValueError(
            f"{what}: expected a unit vector (length 1 within {DIRECTION_TOLERANCE:g}), "
            f"got {[x, y, z]}, length {length:.4g}"
        )
    return x / length, y / length, z / length


def _vector3(values: Sequence[float] | FloatArray, what: str) -> Vector3:
    array = np.asarray(values, dtype=float)
    if array.shape != (3,) or not np.all(np.isfinite(array)):
        raise ValueError(f"{what} must be 3 finite numbers, got {values!r}")
    x, y, z = (float(v) for v in array)
    return x, y, z


@dataclass(frozen=True)
class PointMass:
    """A mass (kg) fixed in link ``link``'s frame (1..5, or 6 for the tool frame) at ``com_mm``,
    that frame's coordinates in mm; ``name`` says which body it stands for."""

    mass_kg: float
    link: int
    com_mm: Vector3 = (0.0, 0.0, 0.0)
    name: str = ""

    def __post_init__(self) -> None:
        if not (np.isfinite(self.mass_kg) and self.mass_kg >= 0.0):
            raise ValueError(f"a mass must be finite and not negative, got {self.mass_kg!r}")
        if self.link not in range(1, N_FRAMES + 1):
            raise ValueError(f"a mass sits on link 1..{N_FRAMES}, got {self.link!r}")
        object.__setattr__(self, "mass_kg", float(self.mass_kg))
        object.__setattr__(self, "com_mm", _vector3(self.com_mm, "a centre of mass"))


@dataclass(frozen=True)
class Loads:
    """The point masses an arm carries and gravity: ``gravity`` a unit vector in the base frame
    (straight down by default), ``g`` its magnitude in m/s^2."""

    masses: tuple[PointMass, ...]
    gravity: Vector3 = (0.0, 0.0, -1.0)
    g: float = STANDARD_GRAVITY

    def __post_init__(self) -> None:
        direction = _vector3(self.gravity, "gravity")
        if abs(float(np.linalg.norm(direction)) - 1.0) > 1e-9:
            raise ValueError(f"gravity must be a unit vector, got {self.gravity!r}")
        if not (np.isfinite(self.g) and self.g >= 0.0):
            raise ValueError(f"g must be finite and not negative, got {self.g!r}")
        object.__setattr__(self, "masses", tuple(self.masses))
        object.__setattr__(self, "gravity", direction)
        object.__setattr__(self, "g", float(self.g))

    @functools.cached_property
    def packed(self) -> PackedLoads:
        """The masses as arrays, for the vectorised sums."""
        frame = np.array([m.link - 1 for m in self.masses], dtype=np.intp)
        com = np.array([m.com_mm for m in self.masses], dtype=float).reshape(-1, 3) / 1000.0
        mass = np.array([m.mass_kg for m in self.masses], dtype=float)
        weight = mass[:, None] * (self.g * np.array(self.gravity))[None, :]
        return PackedLoads(frame, com, weight)


@dataclass(frozen=True)
class PackedLoads:
    """M point masses as arrays: the 0-based index of each one's frame (M,), its centre (M, 3)
    in m in that frame, its weight (M, 3) in N in the base frame."""

    frame: NDArray[np.intp]
    com_m: FloatArray
    weight_n: FloatArray


def tool_load(
    mass_kg: float, offset_mm: Sequence[float] | FloatArray = (0.0, 0.0, 0.0)
) -> PointMass:
    """A mass carried at the tool point, ``offset_mm`` from it in the tool frame (link 6)."""
    return PointMass(mass_kg, N_FRAMES, _vector3(offset_mm, "a tool offset"), "tool")


# The Katana 450 6M90A's links as katana_description publishes them
# (``katanad.kinematics.katana_description``): masses in kg and centres of mass in m in that
# file's link frames, mapped into katanad's link frames below (see KATANA_450_LINKS).
def _published(name: str) -> tuple[float, tuple[float, float, float]]:
    inertial = kd.published(name)
    return inertial.mass_kg, inertial.com_m


_KD_LINK2 = _published("katana_motor2_lift_link")
_KD_LINK3 = _published("katana_motor3_lift_link")
_KD_LINK4 = _published("katana_motor4_lift_link")
_KD_LINK5 = _published("katana_motor5_wrist_roll_link")
# katana_gripper_link: fixed 32.3 mm along link 5's x; its centre -14.379 mm from that.
_GRIPPER_X_M = kd.GRIPPER_JOINT.origin.xyz_mm[0] / 1000.0
_gripper_mass, (_gx, _gy, _gz) = _published(kd.GRIPPER.name)
_KD_GRIPPER = (_gripper_mass, (_GRIPPER_X_M + _gx, _gy, _gz))
# The two fingers: joints 34 mm along the gripper link's x, each centre in its own frame, the
# left finger's frame turned by pi about x (y and z negated); at their zero angle.
_finger_joint, _finger = kd.FINGERS[0]
_KD_FINGER_MASS, (_fx, _fy, _fz) = _finger.inertial.mass_kg, _finger.inertial.com_m
_KD_FINGER_X = _GRIPPER_X_M + _finger_joint.origin.xyz_mm[0] / 1000.0 + _fx
_KD_FINGER_R = (_KD_FINGER_MASS, (_KD_FINGER_X, _fy, _fz))
_KD_FINGER_L = (_KD_FINGER_MASS, (_KD_FINGER_X, -_fy, -_fz))


def _frozen(rows: list[list[float]]) -> FloatArray:
    matrix = np.array(rows, dtype=float)
    matrix.setflags(write=False)
    return matrix


#: katana_description's link frame -> katanad's, per link: the proper rotation M with
#: ``com_katanad = M @ com_theirs`` (its rows are katanad's axes in their frame). See
#: KATANA_450_LINKS for how each follows from the links' geometry.
KD_FRAME_MAP: Mapping[int, FloatArray] = {
    2: _frozen([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]),
    3: _frozen([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]),
    4: _frozen([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]),  # (x, y, z) -> (y, x, -z)
    5: _frozen([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]),  # -> (-y, -x, -z)
}


def _katana_description(
    link: int, published: tuple[float, tuple[float, float, float]], name: str
) -> PointMass:
    mass, com_m = published
    com_mm = KD_FRAME_MAP[link] @ np.array(com_m) * 1000.0
    return PointMass(mass, link, _vector3(com_mm, name), name)


#: The Katana 450 6M90A's moving links beyond joint 1, from katana_description (masses in kg,
#: centres in mm in katanad's link frames; total 2.647 kg). Each centre is mapped from that
#: file's link frame by the link's own geometry, not by the joint zeros (katana_description's
#: zeros differ from katanad's model zero):
#:
#: - link 2 (upper arm), link 3 (forearm): both models put x along the link towards the next
#:   joint (katanad's a2 along x2, a3 along x3; katana_description's joint 3 at (0.19, 0, 0),
#:   joint 4 at (0.139, 0, 0)) and z on the joint's axis with the same sense (the same
#:   rotation, z2 = z3 = -y1 in both): the identity.
#: - link 4 (wrist pitch): katanad's wrist runs along +y4 (link 5 is Rx(-90) Tz(d5)), z4 = z3;
#:   katana_description's runs along +x4 (joint 5 at (0.1473, 0, 0)), its z4 = -z3 (joint 4's
#:   origin is turned by pi about x). So x -> y, z -> -z and, the map being a rotation,
#:   y -> x: (x, y, z) -> (y, x, -z). The centre's z is 0 (it would be immaterial anyway:
#:   joints 2-4 turn about parallel axes, and a z offset lies along them), but its y (5.8 mm,
#:   across the wrist) lands on katanad's +x4.
#: - link 5 (wrist roll) with the gripper body and fingers: both models put the roll axis on z5
#:   through the wrist point 147.3 mm from joint 4 (katanad's frame 5 origin), katanad's pointing
#:   away from joint 4, katana_description's towards it (its z5 = -x4); the angled gripper and
#:   the tool stand off the roll axis at right angles, along katana_description's +x5 (the
#:   gripper link at 0.0323 m, the tool frame at 0.1505 m) and katanad's -y5 (the tool point
#:   d6 along z6 = -y5). So x -> -y, z -> -z, y -> -x: (x, y, z) -> (-y, -x, -z).
#:   ``tests/test_gravity.py`` derives the maps from these features in katanad's own frames.
#:
#: Link 1 and the base are left out: link 1 turns only with joint 1, whose axis is vertical, so
#: under gravity along -z it loads no joint, and even under a tilted gravity its centre, 1.3 mm
#: off joint 1's axis, would give joint 1 about 0.01 N*m per radian of tilt.
KATANA_450_LINKS: tuple[PointMass, ...] = (
    _katana_description(2, _KD_LINK2, "katana_motor2_lift_link"),
    _katana_description(3, _KD_LINK3, "katana_motor3_lift_link"),
    _katana_description(4, _KD_LINK4, "katana_motor4_lift_link"),
    _katana_description(5, _KD_LINK5, "katana_motor5_wrist_roll_link"),
    _katana_description(5, _KD_GRIPPER, "katana_gripper_link"),
    _katana_description(5, _KD_FINGER_R, "katana_r_finger_link"),
    _katana_description(5, _KD_FINGER_L, "katana_l_finger_link"),
)


def mass_positions(q_deg: FloatArray, params: FloatArray, loads: Loads) -> FloatArray:
    """Where the loads' masses are (N, M, 3) in mm, base frame."""
    positions: FloatArray = _positions(link_frames(q_deg, params), loads.packed) * 1000.0
    return positions


def _positions(frames: FloatArray, packed: PackedLoads) -> FloatArray:
    """The masses' positions (N, M, 3) in m from the link frames (N, 6, 3, 4) in mm."""
    on = frames[:, packed.frame]  # (N, M, 3, 4)
    positions: FloatArray = on[..., 3] / 1000.0 + np.einsum(
        "nmij,mj->nmi", on[..., :3], packed.com_m
    )
    return positions


def gravity_torques(q_deg: FloatArray, params: FloatArray, loads: Loads) -> FloatArray:
    """The gravity torque on joints 1..5 (N, 5) in N*m at each row of ``q_deg`` (N, 5 degrees),
    for the model ``params`` (23,) or one per configuration (N, 23).

    ``tau_j = z_j . sum_b (p_b - o_j) x (m_b g g_hat)`` over the masses on links j..6: positive
    when gravity tends to increase q_j. A joint of compliance C (deg/N*m) stands at
    ``q_motor + C * tau``.
    """
    frames = link_frames(q_deg, params)  # (N, 6, 3, 4), mm
    n = frames.shape[0]
    if not loads.masses:
        return np.zeros((n, N_JOINTS))
    packed = loads.packed
    weight = packed.weight_n
    # beyond[j, b]: mass b rides on joint j + 1 (its link is j + 1 or further out).
    beyond = (packed.frame[None, :] >= np.arange(N_JOINTS)[:, None]).astype(float)  # (5, M)
    positions = _positions(frames, packed)  # (N, M, 3), m
    moment = np.cross(positions, weight[None, :, :])  # (N, M, 3): about the base origin
    axes = frames[:, :N_JOINTS, :, 2]  # (N, 5, 3)
    origins = frames[:, :N_JOINTS, :, 3] / 1000.0  # (N, 5, 3), m
    about_base = np.einsum("jm,nmi->nji", beyond, moment)
    force = beyond @ weight  # (5, 3): the weight beyond each joint
    about_joint = about_base - np.cross(origins, force[None, :, :])
    torques: FloatArray = np.einsum("nji,nji->nj", axes, about_joint)
    return torques
