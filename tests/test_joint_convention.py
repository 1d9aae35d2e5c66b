"""The arm's own joint convention, held against the arm's own software.

KNI 4.3's analytical kinematics of the Katana 450 (6M90A/B) is written out below from its
formulas: KNI's motor angles from the configuration's [INIT] values, the three angle corrections
it applies, and the tool position as a sum over the four segments. katanad's model of the same
encoder counts (the CANopen coding, and a KNI arm's mapping from the stock configuration) must
put the tool where KNI does, in the same frame, over the whole stock range; and a campaign over
the emulated stock controller must record, for each pose's counts, the tool where the emulated
tracker saw it. This is the test the first version lacked: katanad, its emulator and its URDF
agreed with each other and were 250 mm from a stock arm.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import yaml
from campaign_plans import small_plan

from katanad.arm.coding import SOFT_LIMITS_COUNTS, STOCK_LIMITS_DEG, counts_to_model
from katanad.arm.kni_arm import JointMapping, encoder_range
from katanad.arm.ros_joints import arm_ros_joints
from katanad.campaign.runner import Campaign
from katanad.drivers.kni.config_file import KniConfig, parse_config
from katanad.kinematics.forward import forward_kinematics
from katanad.kinematics.katana_description import ROS_OFFSET_DEG, ROS_SIGN
from katanad.kinematics.model import INDEX, NOMINAL
from katanad.protocols.katana450 import KNI_CONFIG
from katanad.recording.reader import read_recording

STOCK = parse_config(KNI_CONFIG.read_bytes(), str(KNI_CONFIG))
#: KNI's segment lengths of the 6M90A (mm), the last the paper's 200 mm tool attachment.
SEGMENTS = (190.0, 139.0, 147.3, 200.0)


def kni_angles(config: KniConfig, counts: np.ndarray) -> np.ndarray:
    """KNI's motor angles (rad) of encoder counts (N, 5): angleOffset - (enc - encoderOffset)
    * 2 pi / (encodersPerCycle * rotationDirection)."""
    rows = []
    for j in range(1, 6):
        m = config.motors[j]
        rows.append(
            math.radians(m.angle_offset_deg)
            - (counts[:, j - 1] - m.encoder_offset)
            * 2.0
            * math.pi
            / (m.encoders_per_cycle * m.rotation_direction)
        )
    return np.stack(rows, axis=1)


def kni_tool_position(angles: np.ndarray, segments: tuple[float, ...] = SEGMENTS) -> np.ndarray:
    """KNI's direct kinematics of the 6M90A/B: the tool point (N, 3, mm) of motor angles (N, 5).

    KNI corrects motor 2's angle by -pi/2, motor 3's by -pi and turns motor 4's to pi minus
    itself; the segments' angles from the vertical are then the running sums b, c, d. The last
    segment (the tool) lies along the wrist, swung by the roll about it."""
    l1, l2, l3, l4 = segments
    t1, t2, t3, t4, t5 = angles.T
    b = t2 - math.pi / 2
    c = b + t3 - math.pi
    d = c + math.pi - t4
    radial = l1 * np.sin(b) + l2 * np.sin(c) + l3 * np.sin(d) - l4 * np.cos(d) * np.cos(t5)
    lateral = l4 * np.sin(t5)
    x = np.cos(t1) * radial - np.sin(t1) * lateral
    y = np.sin(t1) * radial + np.cos(t1) * lateral
    z = l1 * np.cos(b) + l2 * np.cos(c) + l3 * np.cos(d) + l4 * np.sin(d) * np.cos(t5)
    return np.stack([x, y, z], axis=1)


def _stock_counts(rng: np.random.Generator, n: int) -> np.ndarray:
    ranges = encoder_range(STOCK)
    return rng.uniform(ranges[:, 0], ranges[:, 1], (n, 5))


def _rigid_fit_residuals(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distances (N,) between ``b`` and ``a`` after the best rigid motion of ``a`` onto ``b``."""
    ca, cb = a.mean(axis=0), b.mean(axis=0)
    u, _, vt = np.linalg.svd((a - ca).T @ (b - cb))
    flip = np.diag([1.0, 1.0, np.sign(np.linalg.det(vt.T @ u.T))])
    rotation = vt.T @ flip @ u.T
    moved = (a - ca) @ rotation.T + cb
    distances: np.ndarray = np.linalg.norm(moved - b, axis=1)
    return distances


def test_the_model_of_a_stock_arms_counts_puts_the_tool_where_knis_kinematics_does() -> None:
    counts = _stock_counts(np.random.default_rng(24), 5000)
    expected = kni_tool_position(kni_angles(STOCK, counts))
    canopen = forward_kinematics(counts_to_model(counts), NOMINAL).position
    mapping = JointMapping.of(STOCK, np.array(STOCK.angle_offsets_deg))
    kni = forward_kinematics(mapping.to_model(counts), NOMINAL).position
    # The same frame, no fit: KNI's base is the model's, at joint 2's axis.
    np.testing.assert_allclose(canopen, expected, atol=1e-6)
    np.testing.assert_allclose(kni, expected, atol=1e-6)


def test_the_fact_check_itself_fails_on_the_old_convention() -> None:
    # The shift the first version used (each KNI range laid onto Table 1's limits) is 250 mm
    # off: the comparison above is not one that any convention passes.
    counts = _stock_counts(np.random.default_rng(25), 500)
    kni_deg = np.degrees(kni_angles(STOCK, counts))
    table1_lower = np.array([-169.5, -30.0, -122.5, -112.0, -168.0])
    low_end = np.minimum(STOCK.angle_offsets_deg, np.add(STOCK.angle_offsets_deg, _ranges()))
    old = forward_kinematics(kni_deg + (table1_lower - low_end), NOMINAL).position
    expected = kni_tool_position(np.radians(kni_deg))
    assert np.median(_rigid_fit_residuals(old, expected)) > 100.0


def _ranges() -> np.ndarray:
    return np.array([STOCK.motors[j].angle_range_deg for j in range(1, 6)])


def test_the_stock_ranges_in_model_angles_are_the_configurations_encoder_ranges() -> None:
    # q1 = K1 - 180, q2 = K2, q3 = K3 - 180, q4 = 90 - K4, q5 = 90 - K5 of K's range from
    # angleOffset over angleRange.
    np.testing.assert_allclose(
        STOCK_LIMITS_DEG,
        [[-173.35, 165.65], [-7.75, 124.25], [-127.3, 117.7], [-197.5, 26.5], [-254.5, 81.5]],
        atol=1e-9,
    )
    # The CANopen profile's soft limits are the stock encoder ranges (within the count KNI's
    # truncation of the far end takes off).
    assert np.abs(SOFT_LIMITS_COUNTS - encoder_range(STOCK)).max() <= 1
    mapping = JointMapping.of(STOCK, np.array(STOCK.angle_offsets_deg))
    # KNI truncates the far end to whole counts: within a count of the stated range.
    np.testing.assert_allclose(mapping.limits_deg(STOCK), STOCK_LIMITS_DEG, atol=0.01)


def test_the_paper_cube_is_reachable_within_the_stock_ranges() -> None:
    rng = np.random.default_rng(26)
    q = rng.uniform(STOCK_LIMITS_DEG[:, 0], STOCK_LIMITS_DEG[:, 1], (100_000, 5))
    tool = forward_kinematics(q, NOMINAL).position
    corner, side = np.array([100.0, -180.0, -71.5]), 360.0
    inside = np.all((tool >= corner) & (tool <= corner + side), axis=1)
    assert 0.05 < inside.mean() < 0.12  # about 8 %
    octant = ((tool[inside] - corner) // (side / 2)).astype(int) @ np.array([4, 2, 1])
    assert set(octant.tolist()) == set(range(8))


def test_a_campaign_over_the_stock_controller_records_the_tool_where_kni_puts_it(
    tmp_path: Path,
) -> None:
    # An error-free arm: the tracker sees the tool where KNI's own kinematics puts it at the
    # counts KNI reports, up to the tracker's registration (a rigid motion) and its noise.
    truth = tmp_path / "ideal.yaml"
    truth.write_text(yaml.safe_dump({"name": "ideal", "serial": 450001, "parameters": {}}))
    plan = small_plan(
        bus={"truth": str(truth), "emulate": "kni"},
        poses={"count": 30},
        write_back={"mode": "off"},
        verification={"enabled": False},
    )
    outcome = Campaign(plan, tmp_path / "c").run()
    assert outcome.status == "done", outcome.status
    records = read_recording(*sorted((tmp_path / "c").glob("campaign*.mcap"))).pose_records()
    counts = np.array([r.encoder for r in records], dtype=float)
    seen = np.array([r.position_mm for r in records])
    segments = (*SEGMENTS[:3], float(NOMINAL[INDEX["d6"]]))
    kni = kni_tool_position(kni_angles(STOCK, counts), segments)
    residual = _rigid_fit_residuals(kni, seen)
    assert residual.mean() <= 0.1, residual


def test_ros_joint_values_are_the_model_angles_as_katana_description_takes_them() -> None:
    # katana_driver publishes KNI's angle minus pi (motor 2: unchanged): so q1..q3 = ros1..ros3,
    # q4 = -90 deg - ros4, q5 = -90 deg - ros5, on a configuration katanad never wrote.
    counts = _stock_counts(np.random.default_rng(27), 200)
    kni = kni_angles(STOCK, counts)
    ros = kni - np.where(np.arange(5) == 1, 0.0, math.pi)
    convention = arm_ros_joints()
    np.testing.assert_allclose(convention.to_model(ros), counts_to_model(counts), atol=1e-9)
    np.testing.assert_allclose(convention.sign, ROS_SIGN)
    np.testing.assert_allclose(convention.offset_deg, ROS_OFFSET_DEG, atol=1e-12)
