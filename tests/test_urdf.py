"""The calibrated model as a URDF, read by a third-party URDF library (yourdfpy): the
calibration target sits where katanad's FK puts the tool, for joint values in the ROS
``katana_driver`` convention, computed here from encoder counts independently of katanad."""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np
import pytest
import yourdfpy
from campaign_plans import small_plan
from cli import run_katanad
from scipy.spatial.transform import Rotation

from katanad.arm.coding import counts_to_model
from katanad.arm.kni_arm import JointMapping
from katanad.arm.kni_store import KniStore
from katanad.campaign.runner import Campaign
from katanad.drivers.kni.config_file import parse_config
from katanad.interchange.params import write_parameters
from katanad.kinematics.forward import forward_kinematics
from katanad.kinematics.model import INDEX, NOMINAL, PAPER_TABLE2, parameters_from_mapping
from katanad.protocols.katana450 import KNI_CONFIG
from katanad.recording.reader import read_recording

JOINTS = (
    "katana_motor1_pan_joint",
    "katana_motor2_lift_joint",
    "katana_motor3_lift_joint",
    "katana_motor4_lift_joint",
    "katana_motor5_wrist_roll_joint",
)


def _with_base_and_beta() -> np.ndarray:
    p = parameters_from_mapping(PAPER_TABLE2)
    for name, value in {"alpha0": 0.02, "a0": 0.3, "theta1": -0.05, "d1": 0.4, "beta2": 0.01,
                        "beta3": -0.008, "a4": 0.05, "a5": -0.03, "d6": 201.2}.items():  # fmt: skip
        p[INDEX[name]] = value
    return p


#: katana_base_link to the model's base frame (katana_description's pan joint height).
BASE_LIFT_MM = np.array([0.0, 0.0, 201.5])

MODELS = {"nominal": NOMINAL, "table2": parameters_from_mapping(PAPER_TABLE2),
          "base-and-beta": _with_base_and_beta()}  # fmt: skip


def _ros_values(config: Path, counts: np.ndarray) -> np.ndarray:
    """katana_driver's joint values of encoder counts, from the configuration's [INIT] values
    (the issue's formula, written out here): KNI's angle, minus pi but for motor 2."""
    kni = parse_config(config.read_bytes(), str(config))
    out = []
    for j in range(1, 6):
        m = kni.motors[j]
        angle = math.radians(m.angle_offset_deg) - (
            counts[j - 1] - m.encoder_offset
        ) * 2 * math.pi / (m.encoders_per_cycle * m.rotation_direction)
        out.append(angle if j == 2 else angle - math.pi)
    return np.array(out)


def _random_counts(config: Path, n: int, seed: int) -> np.ndarray:
    kni = parse_config(config.read_bytes(), str(config))
    rng = np.random.default_rng(seed)
    rows = []
    for j in range(1, 6):
        m = kni.motors[j]
        far = (
            m.encoder_offset - m.angle_range_deg * m.encoders_per_cycle * m.rotation_direction / 360
        )
        low, high = sorted((m.encoder_offset, far))
        rows.append(rng.integers(math.ceil(low) + 200, math.floor(high) - 200, n))
    return np.stack(rows, axis=1)


def _target_mm(robot: yourdfpy.URDF, values: np.ndarray) -> np.ndarray:
    robot.update_cfg(dict(zip(JOINTS, values, strict=True)))
    transform = robot.get_transform("katana_calibration_target", "katana_base_link")
    return np.asarray(transform[:3, 3]) * 1000.0


@pytest.mark.parametrize("model", sorted(MODELS))
def test_the_urdf_target_is_where_katanads_fk_puts_the_tool(tmp_path: Path, model: str) -> None:
    params = MODELS[model]
    write_parameters(tmp_path / "p.yaml", params, {"test": model})
    done = run_katanad("urdf", str(tmp_path / "p.yaml"), "--out", str(tmp_path / "k.urdf"))
    assert done.returncode == 0, done.stderr
    robot = yourdfpy.URDF.load(str(tmp_path / "k.urdf"), load_meshes=False)
    counts = _random_counts(KNI_CONFIG, 40, seed=len(model))
    # The arm's model angles of those counts (the stock mapping).
    q = counts_to_model(counts)
    expected = forward_kinematics(q, params).position + BASE_LIFT_MM
    got = np.array([_target_mm(robot, _ros_values(KNI_CONFIG, c)) for c in counts])
    np.testing.assert_allclose(got, expected, atol=1e-6, rtol=0)


#: katana_description's chain of the Katana 450 6M90A, from its published numbers
#: (katana_450_6m90a.urdf.xacro): per joint, origin xyz (m) and rpy (rad), axis z; and the
#: joint limits (rad) it publishes, KNI's encoder ranges of a stock arm.
PUBLISHED_CHAIN = (
    ((0.0, 0.0, 0.2015), (0.0, 0.0, 0.0)),
    ((0.0, 0.0, 0.0), (math.pi / 2, 0.0, 0.0)),
    ((0.19, 0.0, 0.0), (0.0, 0.0, 0.0)),
    ((0.139, 0.0, 0.0), (math.pi, 0.0, 0.0)),
    ((0.1473, 0.0, 0.0), (math.pi / 2, 0.0, -math.pi / 2)),
)
PUBLISHED_LIMITS = (
    (-3.025528, 2.891097),
    (-0.135228, 2.168572),
    (-2.221804, 2.054223),
    (-2.033309, 1.876133),
    (-2.993240, 2.870985),
)
LINKS = (
    "katana_motor1_pan_link",
    "katana_motor2_lift_link",
    "katana_motor3_lift_link",
    "katana_motor4_lift_link",
    "katana_motor5_wrist_roll_link",
)


def _published_frames(values: np.ndarray) -> list[np.ndarray]:
    """Each arm link's frame (4x4, m) in katana_base_link at ROS joint values (5,), by
    katana_description's chain."""
    frame, frames = np.eye(4), []
    for (xyz, rpy), value in zip(PUBLISHED_CHAIN, values, strict=True):
        origin = np.eye(4)
        origin[:3, :3] = Rotation.from_euler("xyz", rpy).as_matrix()
        origin[:3, 3] = xyz
        turn = np.eye(4)
        turn[:3, :3] = Rotation.from_euler("z", value).as_matrix()
        frame = frame @ origin @ turn
        frames.append(frame)
    return frames


def test_at_nominal_every_link_frame_is_katana_descriptions(tmp_path: Path) -> None:
    write_parameters(tmp_path / "p.yaml", NOMINAL, {})
    done = run_katanad("urdf", str(tmp_path / "p.yaml"), "--out", str(tmp_path / "k.urdf"))
    assert done.returncode == 0, done.stderr
    robot = yourdfpy.URDF.load(str(tmp_path / "k.urdf"), load_meshes=False)
    rng = np.random.default_rng(12)
    lows, highs = np.array(PUBLISHED_LIMITS).T
    for values in rng.uniform(lows, highs, (25, 5)):
        robot.update_cfg(dict(zip(JOINTS, values, strict=True)))
        for link, expected in zip(LINKS, _published_frames(values), strict=True):
            got = np.asarray(robot.get_transform(link, "katana_base_link"))
            np.testing.assert_allclose(got[:3, 3] * 1000.0, expected[:3, 3] * 1000.0, atol=1e-6)
            turned = Rotation.from_matrix(got[:3, :3].T @ expected[:3, :3]).magnitude()
            assert math.degrees(turned) < 1e-6, link


def test_limits_names_meshes_and_inertials_are_katana_descriptions(tmp_path: Path) -> None:
    write_parameters(tmp_path / "p.yaml", NOMINAL, {})
    assert (
        run_katanad("urdf", str(tmp_path / "p.yaml"), "--out", str(tmp_path / "k.urdf")).returncode
        == 0
    )
    robot = yourdfpy.URDF.load(str(tmp_path / "k.urdf"), load_meshes=False)
    assert robot.base_link == "katana_base_link"
    assert list(robot.actuated_joint_names)[:5] == list(JOINTS)
    limits = [(robot.joint_map[n].limit.lower, robot.joint_map[n].limit.upper) for n in JOINTS]
    # The stock configuration's encoder ranges (KNI truncates the far end to a count), as the
    # ROS values katana_description publishes.
    np.testing.assert_allclose(limits, PUBLISHED_LIMITS, atol=2e-6)
    for link in ("katana_base_link", *LINKS, "katana_gripper_link"):
        (visual,) = robot.link_map[link].visuals
        assert visual.geometry.mesh.filename == (
            f"package://katana_description/meshes/katana/{link}.stl"
        )
    assert robot.link_map["katana_motor2_lift_link"].inertial.mass == pytest.approx(0.80174941875)
    assert {"katana_gripper_tool_frame", "katana_r_finger_link", "katana_l_finger_link"} <= set(
        robot.link_map
    )
    text = (tmp_path / "k.urdf").read_text(encoding="utf-8")
    assert "p.yaml" in text.split("-->")[0]  # the header names the calibration


def test_a_written_kni_configuration_counts_each_joint_zero_once(tmp_path: Path) -> None:
    """After katanad wrote the model into a KNI configuration, the ROS node's angles (from the
    rewritten file) include the zero errors; the URDF built from that file and the model file
    still puts the target where the model does."""
    config = tmp_path / "arm.cfg"
    shutil.copyfile(KNI_CONFIG, config)
    params = MODELS["table2"]
    store = KniStore(config)
    before = store.read()
    store.write(params, calibration_id=1)
    write_parameters(tmp_path / "p.yaml", params, {})
    done = run_katanad(
        "urdf",
        str(tmp_path / "p.yaml"),
        "--kni-config",
        str(config),
        "--out",
        str(tmp_path / "k.urdf"),
    )
    assert done.returncode == 0, done.stderr
    robot = yourdfpy.URDF.load(str(tmp_path / "k.urdf"), load_meshes=False)
    counts = _random_counts(config, 20, seed=3)
    q = JointMapping.of(before.config, before.base_angle_offsets_deg).to_model(counts)
    expected = forward_kinematics(q, params).position + BASE_LIFT_MM
    got = np.array([_target_mm(robot, _ros_values(config, c)) for c in counts])
    np.testing.assert_allclose(got, expected, atol=1e-6, rtol=0)


def test_a_campaign_writes_its_calibration_as_a_urdf(tmp_path: Path) -> None:
    plan = small_plan(write_back={"mode": "dry-run"}, verification={"enabled": False})
    outcome = Campaign(plan, tmp_path / "c").run()
    assert outcome.status == "done" and outcome.result is not None
    robot = yourdfpy.URDF.load(str(tmp_path / "c" / "katana.urdf"), load_meshes=False)
    poses = read_recording(tmp_path / "c" / "campaign-001.mcap").poses[:10]
    counts = np.array([p["encoder"] for p in poses])
    expected = forward_kinematics(counts_to_model(counts), outcome.result.parameters).position
    got = np.array([_target_mm(robot, _ros_values(KNI_CONFIG, c)) for c in counts])
    np.testing.assert_allclose(got, expected + BASE_LIFT_MM, atol=1e-6, rtol=0)
    assert "robot_description" in (tmp_path / "c" / "report.md").read_text(encoding="utf-8")


def test_bad_input_is_named_with_exit_2(tmp_path: Path) -> None:
    write_parameters(tmp_path / "p.yaml", NOMINAL, {})
    out = str(tmp_path / "k.urdf")
    missing = run_katanad("urdf", str(tmp_path / "p.yaml"), "--out", out, "--kni-config", "no.cfg")
    assert missing.returncode == 2 and "no.cfg" in missing.stderr
    (tmp_path / "bad.cfg").write_text("[KATANA]\n", encoding="utf-8")
    bad = run_katanad(
        "urdf", str(tmp_path / "p.yaml"), "--out", out, "--kni-config", str(tmp_path / "bad.cfg")
    )
    assert bad.returncode == 2 and "bad.cfg" in bad.stderr
    unwritable = run_katanad("urdf", str(tmp_path / "p.yaml"), "--out", str(tmp_path / "no" / "k"))
    assert unwritable.returncode == 2 and "--out" in unwritable.stderr
    for run in (missing, bad, unwritable):
        assert "Traceback" not in run.stderr
