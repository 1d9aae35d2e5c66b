"""The gravity torque model: link frames, torques as the potential's gradient, the Katana 450's
published link masses in katanad's frames, and the emulator's deflection built on them."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from stock_arm import random_joints

from katanad.arm.coding import counts_to_model, model_directions, model_to_counts_exact
from katanad.emulation.physics import TruthPhysics
from katanad.emulation.truth import Truth, load_truth
from katanad.errors import InputError
from katanad.kinematics.forward import (
    DEG,
    forward_kinematics,
    frame_origins,
    linearise,
    link_frames,
)
from katanad.kinematics.gravity import (
    KATANA_450_LINKS,
    KD_FRAME_MAP,
    STANDARD_GRAVITY,
    Loads,
    PointMass,
    gravity_torques,
    mass_positions,
    tool_load,
)
from katanad.kinematics.model import (
    INDEX,
    NOMINAL,
    PAPER_TABLE2,
    FloatArray,
    parameters_from_mapping,
)

TABLE2 = parameters_from_mapping(PAPER_TABLE2)
PARAMS = {"nominal": NOMINAL, "table2": TABLE2}
TOOL = (tool_load(0.5, (3.0, -7.0, 12.0)),)
LOADS = {"tool": TOOL, "links": KATANA_450_LINKS, "both": (*KATANA_450_LINKS, *TOOL)}
CONFIG = Path(__file__).resolve().parents[1] / "config" / "emulator"


def configurations(seed: int, n: int) -> FloatArray:
    rng = np.random.default_rng(seed)
    return random_joints(rng, n, 0.9)


def positions_m(q_deg: FloatArray, params: FloatArray, masses: tuple[PointMass, ...]) -> FloatArray:
    """Each mass's position (N, M, 3) in m, straight from its link's frame (the tool's from the
    forward kinematics)."""
    frames = link_frames(q_deg, params)
    columns = []
    for m in masses:
        frame = frames[:, m.link - 1]
        columns.append(frame[:, :, 3] + frame[:, :, :3] @ np.array(m.com_mm))
    tool = forward_kinematics(q_deg, params)
    for m, column in zip(masses, columns, strict=True):
        if m.link == 6:
            np.testing.assert_allclose(
                column, tool.position + tool.rotation @ np.array(m.com_mm), atol=1e-9
            )
    return np.stack(columns, axis=1) / 1000.0


def potential(q_deg: FloatArray, params: FloatArray, loads: Loads) -> FloatArray:
    """V(q) = -sum m g g_hat . p(q), J, per configuration."""
    weights = np.array([m.mass_kg for m in loads.masses])[:, None] * (
        loads.g * np.array(loads.gravity)
    )
    v: FloatArray = -np.einsum("nmi,mi->n", positions_m(q_deg, params, loads.masses), weights)
    return v


@pytest.mark.parametrize("params", PARAMS.values(), ids=PARAMS.keys())
def test_link_frames_end_at_the_tool_pose_and_pass_through_the_frame_origins(
    params: FloatArray,
) -> None:
    q = configurations(1, 40)
    frames = link_frames(q, params)
    assert frames.shape == (40, 6, 3, 4)
    pose = forward_kinematics(q, params)
    np.testing.assert_allclose(frames[:, 5, :, 3], pose.position, atol=1e-9)
    np.testing.assert_allclose(frames[:, 5, :, :3], pose.rotation, atol=1e-12)
    np.testing.assert_allclose(frames[:, :, :, 3], frame_origins(q, params), atol=1e-12)
    rotations = frames[..., :3]
    np.testing.assert_allclose(
        np.swapaxes(rotations, -1, -2) @ rotations,
        np.broadcast_to(np.eye(3), rotations.shape),
        atol=1e-12,
    )
    per_configuration = link_frames(q, np.tile(params, (40, 1)))
    np.testing.assert_allclose(per_configuration, frames, atol=1e-12)


@pytest.mark.parametrize("params", PARAMS.values(), ids=PARAMS.keys())
@pytest.mark.parametrize("masses", LOADS.values(), ids=LOADS.keys())
def test_torque_is_minus_the_gradient_of_the_potential_energy(
    masses: tuple[PointMass, ...], params: FloatArray
) -> None:
    q = configurations(2, 25)
    tilted = (math.sin(0.2), 0.1, -math.sqrt(1 - math.sin(0.2) ** 2 - 0.01))
    for loads in (Loads(masses), Loads(masses, gravity=tilted)):
        torques = gravity_torques(q, params, loads)
        h_deg = 1e-3
        for j in range(5):
            step = np.zeros(5)
            step[j] = h_deg
            dv_ddeg = (potential(q + step, params, loads) - potential(q - step, params, loads)) / (
                2 * h_deg
            )
            np.testing.assert_allclose(torques[:, j], -dv_ddeg / DEG, atol=1e-8, rtol=1e-8)


def test_the_stretched_arm_is_pulled_down_by_m_g_l() -> None:
    # q = 0: upper arm and forearm along base +x, horizontal; q2 > 0 lifts them (about -y).
    mass, lever_mm = 1.5, 120.0
    weight = mass * STANDARD_GRAVITY
    on_upper_arm = Loads((PointMass(mass, 2, (lever_mm, 0.0, 0.0)),))
    np.testing.assert_allclose(
        gravity_torques(np.zeros((1, 5)), NOMINAL, on_upper_arm)[0],
        [0.0, -weight * lever_mm / 1000.0, 0.0, 0.0, 0.0],
        atol=1e-12,
    )
    # The tool at (329, -200, 147.3) mm: 329 mm out from joint 2, 139 from joint 3, 0 from
    # joint 4; joint 5's axis is vertical there (the wrist points up), so it feels nothing.
    at_tool = Loads((tool_load(mass),))
    np.testing.assert_allclose(
        gravity_torques(np.zeros((1, 5)), NOMINAL, at_tool)[0],
        [0.0, -weight * 0.329, -weight * 0.139, 0.0, 0.0],
        atol=1e-12,
    )
    # The wrist straight out too (q4 = -90: along the forearm, the roll axis along +x), the
    # tool 200 mm to the side (-y), level: joint 5 carries it at 200 mm, and q5 > 0 (about +x)
    # would lower it. Rolled by q5 = 90 the tool hangs below the roll axis: no torque on it.
    q = np.array([[0.0, 0.0, 0.0, -90.0, 0.0], [0.0, 0.0, 0.0, -90.0, 90.0]])
    np.testing.assert_allclose(
        forward_kinematics(q).position, [[476.3, -200.0, 0.0], [476.3, 0.0, -200.0]], atol=1e-9
    )
    arms = [0.0, -0.4763, -0.2863, -0.1473]
    np.testing.assert_allclose(
        gravity_torques(q, NOMINAL, at_tool),
        weight * np.array([[*arms, 0.2], [*arms, 0.0]]),
        atol=1e-12,
    )


def test_joint_1_feels_gravity_only_when_it_is_tilted() -> None:
    q = configurations(3, 30)
    masses = (*KATANA_450_LINKS, *TOOL)
    upright = gravity_torques(q, TABLE2, Loads(masses))
    assert np.all(np.abs(upright[:, 0]) < 1e-12)
    tilt = math.radians(10.0)
    tilted = gravity_torques(
        q, TABLE2, Loads(masses, gravity=(math.sin(tilt), 0.0, -math.cos(tilt)))
    )
    assert np.all(np.abs(tilted[:, 0]) > 1e-4)
    assert np.median(np.abs(tilted[:, 0])) > 0.1


def test_torques_scale_linearly_with_mass() -> None:
    q = configurations(4, 20)
    masses = (*KATANA_450_LINKS, *TOOL)
    scaled = tuple(dataclasses.replace(m, mass_kg=2.5 * m.mass_kg) for m in masses)
    np.testing.assert_allclose(
        gravity_torques(q, TABLE2, Loads(scaled)),
        2.5 * gravity_torques(q, TABLE2, Loads(masses)),
        rtol=1e-12,
        atol=1e-14,
    )
    # And add up over bodies: the links' torque plus the tool's is both's.
    np.testing.assert_allclose(
        gravity_torques(q, TABLE2, Loads(masses)),
        gravity_torques(q, TABLE2, Loads(KATANA_450_LINKS))
        + gravity_torques(q, TABLE2, Loads(TOOL)),
        atol=1e-12,
    )
    np.testing.assert_array_equal(gravity_torques(q, TABLE2, Loads(())), np.zeros((20, 5)))


def test_vectorised_torques_equal_one_row_at_a_time() -> None:
    q = configurations(5, 15)
    loads = Loads((*KATANA_450_LINKS, *TOOL))
    rows = np.concatenate([gravity_torques(q[i : i + 1], TABLE2, loads) for i in range(15)])
    np.testing.assert_allclose(gravity_torques(q, TABLE2, loads), rows, atol=1e-13)
    one = gravity_torques(q[0], TABLE2, loads)  # a single configuration (5,) is one row
    np.testing.assert_allclose(one, rows[:1], atol=1e-13)
    per_configuration = gravity_torques(q, np.tile(TABLE2, (15, 1)), loads)
    np.testing.assert_allclose(per_configuration, rows, atol=1e-13)


def test_the_tool_mass_alone_is_the_former_jacobian_model() -> None:
    q = configurations(6, 20)
    mass = 0.8
    jac = linearise(q, TABLE2).jacobian  # (N, 3, 23), mm per degree
    thetas = [INDEX[f"theta{j}"] for j in range(1, 6)]
    force = np.array([0.0, 0.0, -mass * STANDARD_GRAVITY])
    former = np.einsum("i,nij->nj", force, jac[:, :, thetas]) / DEG / 1000.0
    np.testing.assert_allclose(
        gravity_torques(q, TABLE2, Loads((tool_load(mass),))), former, atol=1e-12
    )


def test_katana_450_links_carry_katana_descriptions_published_masses() -> None:
    published = {  # katana_450_6m90a.urdf.xacro, kg: links 2..5, the gripper and its fingers
        "katana_motor2_lift_link": 0.80174941875,
        "katana_motor3_lift_link": 0.79241664375,
        "katana_motor4_lift_link": 0.69149323125,
        "katana_motor5_wrist_roll_link": 0.25622555625,
        "katana_gripper_link": 0.0552136183596,
        "katana_r_finger_link": 0.0251722230462,
        "katana_l_finger_link": 0.0251722230462,
    }
    assert {m.name: m.mass_kg for m in KATANA_450_LINKS} == published
    assert abs(sum(m.mass_kg for m in KATANA_450_LINKS) - sum(published.values())) < 1e-9
    assert [m.link for m in KATANA_450_LINKS] == [2, 3, 4, 5, 5, 5, 5]


def _triad(a: FloatArray, b: FloatArray) -> FloatArray:
    """An orthonormal frame (columns) from two perpendicular directions."""
    a = a / np.linalg.norm(a)
    b = b - (b @ a) * a
    b = b / np.linalg.norm(b)
    return np.stack([a, b, np.cross(a, b)], axis=1)


def _frame_map(
    theirs: tuple[FloatArray, FloatArray], ours: tuple[FloatArray, FloatArray]
) -> FloatArray:
    """The rotation taking coordinates in their frame to ours, from two features seen in both."""
    matrix: FloatArray = _triad(*ours) @ _triad(*theirs).T
    return matrix


def test_the_centre_of_mass_map_follows_the_links_geometry() -> None:
    # katana_description's joints (URDF rpy: R = Rz(yaw) Ry(pitch) Rx(roll)).
    joint4 = Rotation.from_euler("xyz", [math.pi, 0.0, 0.0]).as_matrix()
    joint5 = Rotation.from_euler("xyz", [math.pi / 2, 0.0, -math.pi / 2]).as_matrix()
    q = configurations(7, 5)
    frames = link_frames(q, NOMINAL)
    rotation, origin = frames[..., :3], frames[..., 3]
    for n in range(q.shape[0]):

        def seen(link: int, direction: FloatArray, n: int = n) -> FloatArray:
            """A base-frame direction in link ``link``'s frame."""
            vector: FloatArray = rotation[n, link - 1].T @ direction
            return vector

        # Links 2, 3: x towards the next joint, z the joint's own axis, in both.
        for link in (2, 3):
            ours = (seen(link, origin[n, link] - origin[n, link - 1]), np.array([0.0, 0.0, 1.0]))
            theirs = (np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0]))
            np.testing.assert_allclose(_frame_map(theirs, ours), KD_FRAME_MAP[link], atol=1e-12)
        # Link 4: the wrist (joint 4 -> frame 5's origin; theirs along x: joint 5 at (0.1473,
        # 0, 0)) and link 3's z (theirs: joint 4 turned by pi about x).
        ours = (seen(4, origin[n, 4] - origin[n, 3]), seen(4, rotation[n, 2, :, 2]))
        theirs = (np.array([1.0, 0.0, 0.0]), joint4.T @ np.array([0.0, 0.0, 1.0]))
        np.testing.assert_allclose(ours[0], [0.0, 147.3, 0.0], atol=1e-9)  # the wrist is +y4
        np.testing.assert_allclose(_frame_map(theirs, ours), KD_FRAME_MAP[4], atol=1e-12)
        # Link 5: the direction to the tool (theirs along x: tool frame at (0.1505, 0, 0), the
        # gripper link at (0.0323, 0, 0)) and the wrist, from joint 4 out to frame 5's origin
        # (theirs: link 4's x, seen through joint 5's rotation).
        ours = (seen(5, origin[n, 5] - origin[n, 4]), seen(5, origin[n, 4] - origin[n, 3]))
        theirs = (np.array([1.0, 0.0, 0.0]), joint5.T @ np.array([1.0, 0.0, 0.0]))
        np.testing.assert_allclose(ours[0], [0.0, -200.0, 0.0], atol=1e-9)  # the tool is -y5
        np.testing.assert_allclose(ours[1] / 147.3, [0.0, 0.0, 1.0], atol=1e-12)  # roll axis z5
        np.testing.assert_allclose(_frame_map(theirs, ours), KD_FRAME_MAP[5], atol=1e-12)
    published_m = {  # centres of mass in katana_description's link frames (link 5's for the
        # gripper: fixed 0.0323 m out, its centre -0.014379 m from there; fingers 0.034 m
        # further, their centres 0.034 - 0.032216 m out and 0.025167 m to either side)
        "katana_motor2_lift_link": (2, (0.092420, 0.005283, 0.000172)),
        "katana_motor3_lift_link": (3, (0.058036, 0.008963, -0.000187)),
        "katana_motor4_lift_link": (4, (0.050401, 0.005807, 0.000000)),
        "katana_motor5_wrist_roll_link": (5, (-0.003140899, 0.000013920, 0.001680144)),
        "katana_gripper_link": (5, (0.0323 - 0.014379, 0.0, 0.000006)),
        "katana_r_finger_link": (5, (0.0323 + 0.034 + 0.034 - 0.032216, 0.025167, -0.001603)),
        "katana_l_finger_link": (5, (0.0323 + 0.034 + 0.034 - 0.032216, -0.025167, 0.001603)),
    }
    for m in KATANA_450_LINKS:
        link, com_m = published_m[m.name]
        assert m.link == link
        np.testing.assert_allclose(m.com_mm, KD_FRAME_MAP[link] @ np.array(com_m) * 1000.0)
    for matrix in KD_FRAME_MAP.values():
        np.testing.assert_allclose(matrix @ matrix.T, np.eye(3))
        assert np.linalg.det(matrix) == pytest.approx(1.0)


def test_mass_positions_put_the_tool_mass_at_the_tool_point() -> None:
    q = configurations(8, 10)
    pose = forward_kinematics(q, TABLE2)
    loads = Loads((tool_load(1.0), tool_load(1.0, (0.0, 0.0, 10.0))))
    positions = mass_positions(q, TABLE2, loads)
    np.testing.assert_allclose(positions[:, 0], pose.position, atol=1e-9)
    np.testing.assert_allclose(positions[:, 1], pose.position + 10.0 * pose.rotation[:, :, 2])


@pytest.mark.parametrize("backlash", [False, True])
def test_the_emulated_arm_stands_at_the_motor_angle_plus_compliance_times_torque(
    backlash: bool,
) -> None:
    truth = Truth(
        params=TABLE2,
        deflection=True,
        tool_mass_kg=0.5,
        tool_offset_mm=np.array([0.0, 5.0, 20.0]),
        compliance_deg_per_nm=np.array([0.0, 0.004, 0.006, 0.008, 0.003]),
        backlash=backlash,
        backlash_deg=np.array([0.03, 0.05, 0.05, 0.04, 0.03]),
    )
    physics = TruthPhysics(truth)
    loads = Loads((*KATANA_450_LINKS, tool_load(0.5, (0.0, 5.0, 20.0))))
    directions = np.array([1.0, -1.0, 1.0, 0.0, -1.0])
    # The emulator tells the travel's sign in counts; play is taken up in model degrees.
    play = 0.5 * truth.backlash_deg * model_directions(directions) if backlash else np.zeros(5)
    for q in configurations(9, 8):
        counts = model_to_counts_exact(q)
        motor = counts_to_model(counts)
        tau = gravity_torques(motor, TABLE2, loads)[0]
        expected = motor - play + truth.compliance_deg_per_nm * tau
        np.testing.assert_allclose(physics.joint_angles(counts, directions), expected, atol=1e-12)
        assert np.abs(expected - motor + play).max() > 1e-3  # it does bend
    bare = TruthPhysics(dataclasses.replace(truth, deflection=False, backlash=False))
    np.testing.assert_allclose(bare.joint_angles(counts, directions), motor, atol=1e-12)


def test_a_truth_file_names_the_links_and_the_tool_offset(tmp_path: Path) -> None:
    shipped = load_truth(CONFIG / "paper-table2.yaml")
    assert not shipped.deflection
    assert shipped.link_masses == KATANA_450_LINKS
    path = tmp_path / "truth.yaml"
    path.write_text(
        "deflection: {enabled: true, tool_mass_kg: 0.3, links: none, tool_offset_mm: [1, 2, 3]}"
    )
    truth = load_truth(path)
    assert truth.link_masses == ()
    assert truth.gravity_loads.masses == (tool_load(0.3, (1.0, 2.0, 3.0)),)
    path.write_text("deflection: {enabled: true, tool_mass_kg: 0.3}")
    assert load_truth(path).gravity_loads.masses == (*KATANA_450_LINKS, tool_load(0.3))
    for text, message in (
        ("deflection: {links: meshlab}", "deflection: links must be one of"),
        ("deflection: {tool_offset_mm: [1, 2]}", "deflection: tool_offset_mm must list 3"),
        ("deflection: {tool_mass_kg: -0.5}", "not negative"),
    ):
        path.write_text(text)
        with pytest.raises(InputError, match=message) as info:
            load_truth(path)
        assert str(path) in str(info.value)


@pytest.mark.parametrize(
    ("build", "message"),
    [
        (lambda: PointMass(1.0, 7), "link 1..6"),
        (lambda: PointMass(-1.0, 2), "not negative"),
        (lambda: PointMass(1.0, 2, (1.0, 2.0)), "3 finite numbers"),
        (lambda: Loads((), gravity=(0.0, 0.0, -2.0)), "unit vector"),
    ],
)
def test_bad_loads_are_refused(build: Callable[[], object], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        build()
