"""The Table 1 model: reference points, analytic Jacobian, inverse kinematics."""

from __future__ import annotations

import numpy as np
import pytest
from stock_arm import random_joints

from katanad.arm.coding import STOCK_LIMITS_DEG
from katanad.kinematics.forward import (
    euler_zxz,
    forward_kinematics,
    linearise,
    rotation_angle,
    wrap_degrees,
    zxz_matrix,
)
from katanad.kinematics.inverse import inverse_kinematics
from katanad.kinematics.model import (
    N_PARAMETERS,
    NOMINAL,
    PAPER_TABLE2,
    PARAMETER_NAMES,
    ParameterError,
    parameters_from_mapping,
)


def random_configurations(rng: np.random.Generator, n: int, shrink: float = 0.9) -> np.ndarray:
    return random_joints(rng, n, shrink)


def test_reference_points_pin_the_conventions() -> None:
    pose = forward_kinematics(np.array([[0, 0, 0, 0, 0], [0, 90, 0, 0, 0]], dtype=float))
    np.testing.assert_allclose(pose.position[0], [329.0, -200.0, 147.3], atol=1e-9)
    np.testing.assert_allclose(pose.position[1], [-147.3, -200.0, 329.0], atol=1e-9)


def test_parameter_names_are_the_papers_23() -> None:
    assert len(PARAMETER_NAMES) == N_PARAMETERS == 23
    assert PARAMETER_NAMES[:4] == ("alpha0", "a0", "theta1", "d1")
    assert PARAMETER_NAMES[-1] == "d6"


def test_zero_offset_adds_to_the_joint_angle() -> None:
    q = np.array([[10.0, 20.0, -30.0, 40.0, 50.0]])
    shifted = parameters_from_mapping({"theta3": 1.5})
    q_plus = q + np.array([[0, 0, 1.5, 0, 0]])
    np.testing.assert_allclose(
        forward_kinematics(q, shifted).position, forward_kinematics(q_plus).position, atol=1e-9
    )


def test_unknown_parameter_name_is_refused() -> None:
    with pytest.raises(ParameterError, match="thetta2"):
        parameters_from_mapping({"thetta2": 0.1})


def test_rotation_is_orthonormal_and_euler_round_trips() -> None:
    rng = np.random.default_rng(3)
    pose = forward_kinematics(random_configurations(rng, 50))
    r = pose.rotation
    np.testing.assert_allclose(
        r @ np.swapaxes(r, 1, 2), np.broadcast_to(np.eye(3), r.shape), atol=1e-12
    )
    phi, theta, psi = np.radians(pose.euler_zxz()).T

    def rz(a: np.ndarray) -> np.ndarray:
        c, s = np.cos(a), np.sin(a)
        o, i = np.zeros_like(a), np.ones_like(a)
        return np.stack(
            [np.stack([c, -s, o], -1), np.stack([s, c, o], -1), np.stack([o, o, i], -1)], -2
        )

    def rx(a: np.ndarray) -> np.ndarray:
        c, s = np.cos(a), np.sin(a)
        o, i = np.zeros_like(a), np.ones_like(a)
        return np.stack(
            [np.stack([i, o, o], -1), np.stack([o, c, -s], -1), np.stack([o, s, c], -1)], -2
        )

    np.testing.assert_allclose(rz(phi) @ rx(theta) @ rz(psi), r, atol=1e-12)


def test_per_configuration_parameters_match_shared_ones() -> None:
    rng = np.random.default_rng(4)
    q = random_configurations(rng, 6)
    params = NOMINAL + rng.normal(0, 0.2, N_PARAMETERS)
    shared = forward_kinematics(q, params).position
    per_pose = forward_kinematics(q, np.tile(params, (6, 1))).position
    np.testing.assert_allclose(per_pose, shared, atol=1e-12)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_analytic_jacobian_matches_central_differences(seed: int) -> None:
    rng = np.random.default_rng(seed)
    q = random_configurations(rng, 20)
    params = NOMINAL + rng.normal(0, 0.3, N_PARAMETERS)
    analytic = linearise(q, params, orientation=True).jacobian
    h = 1e-5
    numeric = np.zeros_like(analytic)
    for k in range(N_PARAMETERS):
        step = np.zeros(N_PARAMETERS)
        step[k] = h
        up, down = forward_kinematics(q, params + step), forward_kinematics(q, params - step)
        numeric[:, :3, k] = (up.position - down.position) / (2 * h)
        numeric[:, 3:, k] = wrap_degrees(up.euler_zxz() - down.euler_zxz()) / (2 * h)
    # 1e-6 relative to the column's size: a wrong axis or sign is off by order one.
    scale = np.abs(numeric).max(axis=(0, 1), keepdims=True)
    assert np.all(np.abs(analytic - numeric) <= 1e-6 * scale + 1e-9)


def test_length_parameters_move_the_tool_by_their_own_amount() -> None:
    rng = np.random.default_rng(5)
    jac = linearise(random_configurations(rng, 30)).jacobian
    for name in ("a0", "d1", "a1", "d2", "a2", "a3", "a4", "d5", "a5", "d6"):
        column = jac[:, :, PARAMETER_NAMES.index(name)]
        np.testing.assert_allclose(np.linalg.norm(column, axis=1), 1.0, atol=1e-12)


@pytest.mark.parametrize("truth", ["nominal", "table2"])
def test_inverse_kinematics_round_trip(truth: str) -> None:
    params = NOMINAL if truth == "nominal" else parameters_from_mapping(PAPER_TABLE2)
    rng = np.random.default_rng(6)
    q = random_configurations(rng, 500, shrink=0.8)
    target = forward_kinematics(q, params).position
    # Away from the joint-1 singularity (tool sweeping the base axis at the lateral offset).
    lateral = 200.0 * np.abs(np.cos(np.radians(q[:, 4])))
    regular = np.hypot(target[:, 0], target[:, 1]) > lateral + 20.0
    result = inverse_kinematics(
        target, q[:, 1] + q[:, 2] + q[:, 3], q[:, 4], params, limits_deg=STOCK_LIMITS_DEG
    )
    assert result.ok[regular].all()
    reached = forward_kinematics(result.q[result.ok], params).position
    np.testing.assert_allclose(reached, target[result.ok], atol=1e-6)
    pitch = result.q[result.ok, 1:4].sum(axis=1)
    np.testing.assert_allclose(wrap_degrees(pitch - q[result.ok, 1:4].sum(axis=1)), 0.0, atol=1e-9)


def test_inverse_kinematics_refuses_unreachable_and_out_of_limit_targets() -> None:
    far = inverse_kinematics(np.array([[2000.0, 0.0, 0.0]]), 0.0, 0.0, limits_deg=STOCK_LIMITS_DEG)
    assert not far.ok[0]
    # Both elbow branches of this target need joint 2 below its stop at -7.75 deg.
    q = np.array([[0.0, -50.0, 20.0, 10.0, 30.0]])
    result = inverse_kinematics(
        forward_kinematics(q).position, q[0, 1:4].sum(), q[0, 4], limits_deg=STOCK_LIMITS_DEG
    )
    assert not result.ok[0]


def test_inverse_kinematics_respects_the_limit_margin() -> None:
    # The only branch inside the limits has q2 = -4, 3.75 deg above joint 2's stop at -7.75
    # (the other puts q2 a turn away, at 339): a margin of 2 takes it, a margin of 6 refuses it.
    q = np.array([[0.0, -4.0, -20.0, -60.0, 30.0]])
    target = forward_kinematics(q).position
    near, far = (
        inverse_kinematics(
            target, q[0, 1:4].sum(), q[0, 4], margin_deg=margin, limits_deg=STOCK_LIMITS_DEG
        )
        for margin in (2.0, 6.0)
    )
    assert near.ok[0] and not far.ok[0]
    np.testing.assert_allclose(near.q, q, atol=1e-9)


def test_zxz_matrix_inverts_euler_angles() -> None:
    rng = np.random.default_rng(8)
    rotation = forward_kinematics(random_configurations(rng, 40)).rotation
    np.testing.assert_allclose(zxz_matrix(euler_zxz(rotation)), rotation, atol=1e-12)
    assert np.all(rotation_angle(rotation, rotation) < 1e-5)
    tilted = zxz_matrix(euler_zxz(rotation) + np.array([0.0, 0.5, 0.0]))
    np.testing.assert_allclose(rotation_angle(rotation, tilted), 0.5, atol=1e-6)
