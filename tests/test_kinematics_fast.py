"""The fast paths (constant link transforms, scalar single configuration and single target)
agree with the general walk and the vectorised IK; correctness only, speed is in tools/bench.py."""

from __future__ import annotations

import numpy as np
import pytest
from stock_arm import random_joints

from katanad.arm.coding import STOCK_LIMITS_DEG
from katanad.kinematics.chain import BLOCK, JointFrame, _joint_cos_sin, pose_one
from katanad.kinematics.forward import forward_kinematics, linearise, link_transforms
from katanad.kinematics.inverse import _joint_column, _solve3_floats, inverse_kinematics
from katanad.kinematics.model import (
    INDEX,
    N_PARAMETERS,
    NOMINAL,
    PAPER_TABLE2,
    parameters_from_mapping,
)

POSITION_MM = 1e-9
ROTATION = 1e-12


def random_parameters(rng: np.random.Generator) -> np.ndarray:
    """Nominal plus errors on all 23, the betas and the base terms (alpha0, a0, theta1, d1)
    among them, larger than any real arm's so a wrong convention cannot hide."""
    params = NOMINAL + rng.normal(0.0, 0.5, N_PARAMETERS)
    for name, size in (("beta2", 1.0), ("beta3", 1.0), ("a0", 5.0), ("d1", 5.0)):
        params[INDEX[name]] += rng.uniform(-size, size)
    assert np.all(params[[INDEX[n] for n in ("beta2", "beta3", "alpha0", "a0", "d1")]] != 0)
    return params


def random_configurations(rng: np.random.Generator, n: int, shrink: float = 1.0) -> np.ndarray:
    return random_joints(rng, n, shrink)


def general_walk(q: np.ndarray, params: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The reference: per-configuration parameters always take the elementary walk."""
    pose = forward_kinematics(q, np.tile(params, (len(q), 1)))
    return pose.position, pose.rotation


@pytest.mark.parametrize("seed", range(5))
def test_batch_fast_path_matches_the_general_walk(seed: int) -> None:
    rng = np.random.default_rng(seed)
    params = random_parameters(rng)
    # More than one block, the last one partial, and angles beyond the limits.
    q = np.vstack([random_configurations(rng, BLOCK + 37), rng.uniform(-400, 400, (50, 5))])
    pose = forward_kinematics(q, params)
    position, rotation = general_walk(q, params)
    np.testing.assert_allclose(pose.position, position, rtol=0, atol=POSITION_MM)
    np.testing.assert_allclose(pose.rotation, rotation, rtol=0, atol=ROTATION)


@pytest.mark.parametrize("seed", range(5))
def test_single_configuration_matches_the_general_walk(seed: int) -> None:
    rng = np.random.default_rng(100 + seed)
    params = random_parameters(rng)
    q = np.vstack([random_configurations(rng, 40), rng.uniform(-400, 400, (10, 5))])
    position, rotation = general_walk(q, params)
    for k, row in enumerate(q):
        for shaped in (row, row[None, :], list(row)):
            pose = forward_kinematics(shaped, params)
            assert pose.position.shape == (1, 3) and pose.rotation.shape == (1, 3, 3)
            np.testing.assert_allclose(pose.position[0], position[k], rtol=0, atol=POSITION_MM)
            np.testing.assert_allclose(pose.rotation[0], rotation[k], rtol=0, atol=ROTATION)


def test_fast_paths_keep_shapes_and_refusals() -> None:
    empty = forward_kinematics(np.zeros((0, 5)))
    assert empty.position.shape == (0, 3) and empty.rotation.shape == (0, 3, 3)
    with pytest.raises(ValueError, match="5 columns"):
        forward_kinematics(np.zeros((5, 1)))
    with pytest.raises(ValueError, match="23 entries"):
        forward_kinematics(np.zeros(5), np.zeros(22))
    # An infinite angle gives NaN, as the vectorised walk does, not an exception.
    with np.errstate(invalid="ignore"):
        assert np.isnan(forward_kinematics(np.array([np.inf, 0, 0, 0, 0])).position).all()


def test_link_transforms_are_cached_per_parameter_values() -> None:
    params = parameters_from_mapping(PAPER_TABLE2)
    assert link_transforms(params) is link_transforms(params.copy())
    assert link_transforms(params) is not link_transforms(NOMINAL)
    assert not link_transforms(params).transposed.flags.writeable


def test_joint_frames_give_the_jacobian_joint_columns() -> None:
    rng = np.random.default_rng(7)
    params = random_parameters(rng)
    links = link_transforms(params)
    q = random_configurations(rng, 20)
    jacobian = linearise(q, params).jacobian
    for row, jac in zip(q, jacobian, strict=True):
        frames: list[JointFrame] = []
        pose = pose_one(list(row), links, frames)
        point = (pose[3], pose[7], pose[11])
        for joint, (axis, origin) in enumerate(frames):
            column = _joint_column(axis, origin, point)
            np.testing.assert_allclose(column, jac[:, INDEX[f"theta{joint + 1}"]], atol=1e-9)


def test_half_angle_cos_sin_match_numpy_over_many_turns() -> None:
    rng = np.random.default_rng(8)
    q = np.vstack(
        [
            rng.uniform(-1000, 1000, (2000, 5)),
            np.array([[180, -180, 90, -90, 0], [540, 1e-9, 0, 0, 0]]),
        ]
    )
    cos, sin = _joint_cos_sin(q)
    np.testing.assert_allclose(cos, np.cos(np.radians(q.T)), rtol=0, atol=1e-14)
    np.testing.assert_allclose(sin, np.sin(np.radians(q.T)), rtol=0, atol=1e-14)


def test_scalar_solve_matches_the_pseudo_inverse() -> None:
    rng = np.random.default_rng(9)
    for _ in range(50):
        basis = rng.normal(size=(3, 3))
        rhs = rng.normal(size=3)
        columns = [tuple(map(float, basis[:, k])) for k in range(3)]
        x = _solve3_floats(*columns, tuple(map(float, rhs)))
        np.testing.assert_allclose(x, np.linalg.pinv(basis) @ rhs, rtol=1e-9, atol=1e-12)
    # Two equal columns: singular, so the minimum-norm least-squares step, not a division by 0.
    singular = np.array([[1.0, 1.0, 0.0], [2.0, 2.0, 1.0], [0.0, 0.0, 3.0]])
    rhs = np.array([1.0, -1.0, 2.0])
    columns = [tuple(map(float, singular[:, k])) for k in range(3)]
    x = _solve3_floats(*columns, tuple(map(float, rhs)))
    np.testing.assert_allclose(x, np.linalg.pinv(singular) @ rhs, atol=1e-12)


@pytest.mark.parametrize("model", ["nominal", "table2", "random"])
def test_single_target_ik_agrees_with_the_vectorised_path(model: str) -> None:
    rng = np.random.default_rng(10)
    params = {
        "nominal": NOMINAL,
        "table2": parameters_from_mapping(PAPER_TABLE2),
        "random": random_parameters(rng),
    }[model]
    q = random_configurations(rng, 300)
    targets = forward_kinematics(q, params).position
    pitch, roll = q[:, 1:4].sum(axis=1), q[:, 4]
    batch = inverse_kinematics(
        targets, pitch, roll, params, margin_deg=2.0, limits_deg=STOCK_LIMITS_DEG
    )
    assert batch.ok.mean() > 0.8
    for k in range(len(q)):
        one = inverse_kinematics(
            targets[k], pitch[k], roll[k], params, margin_deg=2.0, limits_deg=STOCK_LIMITS_DEG
        )
        assert one.q.shape == (1, 5) and one.ok.shape == (1,) and one.residual_mm.shape == (1,)
        assert one.ok[0] == batch.ok[k]
        if one.ok[0]:
            np.testing.assert_allclose(one.q[0], batch.q[k], rtol=0, atol=1e-6)
            assert one.residual_mm[0] < 1e-6
            reached = forward_kinematics(one.q, params).position[0]
            np.testing.assert_allclose(reached, targets[k], rtol=0, atol=1e-6)


def test_single_target_ik_refuses_what_the_vectorised_path_refuses() -> None:
    targets = np.array([[2000.0, 0.0, 0.0], [0.0, 0.0, 0.0], [300.0, -200.0, 150.0]])
    pitch, roll = np.array([0.0, 30.0, 0.0]), np.array([0.0, 10.0, 0.0])
    batch = inverse_kinematics(targets, pitch, roll, limits_deg=STOCK_LIMITS_DEG)
    for k in range(len(targets)):
        one = inverse_kinematics(
            targets[k : k + 1], pitch[k : k + 1], roll[k], limits_deg=STOCK_LIMITS_DEG
        )
        assert one.ok[0] == batch.ok[k]
        np.testing.assert_array_equal(np.isnan(one.q), np.isnan(batch.q[k : k + 1]))
