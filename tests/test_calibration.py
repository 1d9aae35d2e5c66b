"""Influence analysis, identifiability and the three identification methods on simulated data."""

from __future__ import annotations

import numpy as np
import pytest
from stock_arm import STOCK_WORKSPACE

from katanad.calibration.identify import IdentificationError, Options, identify, pose_errors
from katanad.calibration.influence import influence
from katanad.calibration.methods import PaperOptions
from katanad.calibration.problem import (
    JointEffectModel,
    JointEffects,
    Measurements,
    effective_joints,
    extend,
    linearise_extended,
    predict,
)
from katanad.kinematics.gravity import KATANA_450_LINKS, Loads, gravity_torques, tool_load
from katanad.kinematics.model import INDEX, IS_ANGLE, NOMINAL, PARAMETER_NAMES, FloatArray
from katanad.poses.iso9283 import cube_poses
from katanad.simulation import simulate_measurements


def test_influence_of_lengths_is_their_step_and_k_peaks_at_one() -> None:
    result = influence(cube_poses(STOCK_WORKSPACE, 30, seed=3).q_deg)
    lengths = result.displacement_mm[:, ~IS_ANGLE]
    np.testing.assert_allclose(lengths, 0.1, atol=1e-9)
    np.testing.assert_allclose(result.k.max(axis=1), 1.0)
    assert np.all(result.k >= 0) and np.all(result.k <= 1)


def test_influence_depends_on_configuration_as_the_paper_says() -> None:
    # Paper section 3.2: at theta1..3, theta5 = 0 and theta4 = 80 deg, theta4 outweighs theta3.
    at = influence(np.array([[0.0, 0.0, 0.0, 80.0, 0.0]])).displacement_mm[0]
    assert at[INDEX["theta4"]] > at[INDEX["theta3"]]
    # And over the cube, theta3 outweighs theta2 at some poses though not on average.
    cube = influence(cube_poses(STOCK_WORKSPACE).q_deg)
    t2, t3 = cube.displacement_mm[:, INDEX["theta2"]], cube.displacement_mm[:, INDEX["theta3"]]
    assert t2.mean() > t3.mean() and np.any(t3 > t2)


def test_influence_matches_the_linearisation_for_small_steps() -> None:
    q = cube_poses(STOCK_WORKSPACE, 10, seed=4).q_deg
    jac = linearise_extended(q, extend(NOMINAL))[1][:, :, :23]
    steps = np.where(IS_ANGLE, 0.05, 0.1)
    linear = np.linalg.norm(jac * steps, axis=1)
    np.testing.assert_allclose(influence(q).displacement_mm, linear, rtol=2e-3, atol=1e-6)


def test_identifiability_finds_the_dependent_pair_from_the_data(
    simulated: tuple[Measurements, Measurements],
) -> None:
    calibration, _ = simulated
    result = identify(calibration, options=Options(candidates=PARAMETER_NAMES))
    ident = result.identifiability
    # Position data cannot separate d5 from alpha5, nor a5 from theta5: same tool motion.
    held = {d.name: set(d.partners) for d in ident.dependencies}
    assert held == {"alpha5": {"d5"}, "a5": {"theta5"}}
    assert ident.rank == 21
    report = result.to_json()
    assert report["observability"]["rank"] == 21
    assert set(report["fixed"]) == {"alpha5", "a5"}


def test_identifiability_follows_the_poses_not_a_list(table2_truth: FloatArray) -> None:
    # Never rolling the wrist (q5 fixed) takes away what separates some wrist parameters: the
    # analysis must hold more of them than with a rolling wrist.
    poses = cube_poses(STOCK_WORKSPACE, 60, seed=5).q_deg.copy()
    poses[:, 4] = 30.0
    data, _ = simulate_measurements(poses, table2_truth, np.random.default_rng(0))
    held = {d.name: set(d.partners) for d in identify(data).identifiability.dependencies}
    assert held["alpha5"] == {"d5"}
    assert "theta5" in held and "d6" in held


def test_lm_reaches_the_measurement_noise_floor(
    simulated: tuple[Measurements, Measurements], table2_truth: FloatArray
) -> None:
    calibration, validation = simulated
    result = identify(calibration, validation, Options(method="lm"))
    oracle = pose_errors(validation, extend(table2_truth))["dp"]
    after = result.validation["after"]["dp"] if result.validation else np.inf
    assert after <= 1.10 * oracle
    assert result.validation is not None and result.validation["before"]["dp"] > 10 * oracle


def test_lm_recovers_the_injected_errors_within_their_standard_errors(
    simulated: tuple[Measurements, Measurements], table2_truth: FloatArray
) -> None:
    calibration, _ = simulated
    result = identify(calibration)
    for name in result.identifiability.identified:
        if name == "d5":  # carries alpha5's effect: d5 - d6 * rad(alpha5 - 90)
            truth = table2_truth[INDEX["d5"]] - 200.0 * np.radians(
                table2_truth[INDEX["alpha5"]] - 90.0
            )
        else:
            truth = table2_truth[INDEX[name]]
        error = result.parameters[INDEX[name]] - truth
        assert abs(error) < 5 * result.std_errors[name] + 1e-4, name
    assert result.parameters[INDEX["alpha5"]] == NOMINAL[INDEX["alpha5"]]


@pytest.mark.parametrize("method", ["standard", "influence"])
def test_paper_methods_reduce_the_error_and_converge_with_passes(
    method: str, simulated: tuple[Measurements, Measurements]
) -> None:
    calibration, validation = simulated
    one = identify(calibration, validation, Options(method=method))  # type: ignore[arg-type]
    many = identify(calibration, validation, Options(method=method, paper=PaperOptions(passes=40)))  # type: ignore[arg-type]
    assert one.validation is not None and many.validation is not None
    before = one.validation["before"]["dp"]
    assert one.validation["after"]["dp"] < 0.8 * before
    assert many.validation["after"]["dp"] < 0.5 * one.validation["after"]["dp"]


def test_influence_method_iterates_longer_with_a_smaller_gain(
    simulated: tuple[Measurements, Measurements],
) -> None:
    calibration, _ = simulated
    fast = identify(calibration, options=Options(method="influence", paper=PaperOptions(gain=0.8)))
    slow = identify(calibration, options=Options(method="influence", paper=PaperOptions(gain=0.2)))
    assert slow.iterations > fast.iterations


def test_base_transform_is_identified_alongside(table2_truth: FloatArray) -> None:
    rng = np.random.default_rng(9)
    q = cube_poses(STOCK_WORKSPACE, 118, seed=6).q_deg
    data, _ = simulate_measurements(q, table2_truth, rng)
    # The tracker's base survey is off by 0.8 mm and 0.1 deg about x.
    base = np.array([0.8, -0.5, 0.3, 0.1, 0.0, 0.0])
    shifted = Measurements(
        data.q_deg,
        predict(data.q_deg, extend(table2_truth, base)).position + rng.normal(0, 0.01, (118, 3)),
    )
    plain = identify(shifted)
    with_base = identify(shifted, options=Options(identify_base=True))
    assert with_base.calibration_error["after"]["dp"] < 0.03
    assert with_base.calibration_error["after"]["dp"] < 0.5 * plain.calibration_error["after"]["dp"]
    # Base rotation about z duplicates theta1: found from the data and held.
    assert "base_rz" in with_base.identifiability.fixed
    assert "base_transform" in with_base.to_json()


def test_a_bumped_marker_is_reported_and_can_be_rejected(
    simulated: tuple[Measurements, Measurements],
) -> None:
    calibration, validation = simulated
    bumped = calibration.position_mm.copy()
    bumped[17] += [1.5, -1.0, 0.5]
    data = Measurements(calibration.q_deg, bumped, None, calibration.pose_id)
    flagged = identify(data, validation)
    assert [o.pose_id for o in flagged.outliers] == [calibration.pose_id[17]]
    assert flagged.rejected == []
    cleaned = identify(data, validation, Options(reject_outliers=True))
    assert cleaned.rejected == [calibration.pose_id[17]]
    assert cleaned.calibration_poses == len(calibration) - 1
    assert cleaned.validation is not None and flagged.validation is not None
    assert cleaned.validation["after"]["dp"] < flagged.validation["after"]["dp"]


def test_too_few_poses_is_refused(simulated: tuple[Measurements, Measurements]) -> None:
    calibration, _ = simulated
    with pytest.raises(
        IdentificationError, match="5 calibration pose\\(s\\) give 15 equations for 17"
    ):
        identify(calibration.subset(np.arange(5)))


def test_base_identification_needs_lm(simulated: tuple[Measurements, Measurements]) -> None:
    with pytest.raises(IdentificationError, match="lm only"):
        identify(simulated[0], options=Options(method="standard", identify_base=True))


def test_one_pose_repeated_is_refused_for_its_spread(
    simulated: tuple[Measurements, Measurements],
) -> None:
    calibration, _ = simulated
    same = Measurements(
        np.repeat(calibration.q_deg[:1], 118, axis=0),
        np.repeat(calibration.position_mm[:1], 118, axis=0),
        None,
        tuple(f"p{i}" for i in range(118)),
    )
    with pytest.raises(IdentificationError, match="only 1 distinct joint configuration"):
        identify(same)
    # Five distinct configurations are still too few for the paper's 17 candidates (need 6).
    few = Measurements(
        np.repeat(calibration.q_deg[:5], 24, axis=0)[:118],
        np.repeat(calibration.position_mm[:5], 24, axis=0)[:118],
        None,
        same.pose_id,
    )
    with pytest.raises(IdentificationError, match="only 5 distinct joint configuration"):
        identify(few)


@pytest.mark.parametrize("value", [1e300, -1e7, 6000.0])
def test_a_tool_point_beyond_any_reach_is_refused_naming_the_pose(
    simulated: tuple[Measurements, Measurements], value: float
) -> None:
    calibration, _ = simulated
    position = calibration.position_mm.copy()
    position[7, 0] = value
    bad = Measurements(calibration.q_deg, position, None, calibration.pose_id)
    with pytest.raises(IdentificationError, match=f"pose {calibration.pose_id[7]}: a tool point"):
        identify(bad)
    # In the held-out poses too, before any work is done.
    with pytest.raises(IdentificationError, match="beyond any reach"):
        identify(calibration, bad)


def test_motor_angles_invert_the_joint_effects() -> None:
    """Commanding through compliance and play: the motor angles the model gives, run forwards
    through the same model, land on the joint angles asked for."""
    rng = np.random.default_rng(3)
    q = rng.uniform(-60, 60, (20, 5))
    approach = rng.choice([-1.0, 1.0], (20, 5))
    loads = Loads((*KATANA_450_LINKS, tool_load(0.5)))
    effects = np.array([0.0, 0.004, 0.006, 0.008, 0.0, 0.03, 0.05, 0.05, 0.04, 0.03])
    model = JointEffectModel.stored(effects, loads)
    motor = model.motor_angles(q, NOMINAL, approach)
    landed = effective_joints(
        motor,
        extend(NOMINAL, effects=effects),
        JointEffects(gravity_torques(motor, NOMINAL, loads), approach),
    )
    np.testing.assert_allclose(landed, q, atol=1e-9)
    # The bound verification and the ISO test keep inside the limits holds either way round
    # (the torque at the motor angles differs from that at q by a hair).
    bound = model.largest_correction_deg(q, NOMINAL)
    for sign in (1.0, -1.0):
        moved = np.abs(model.motor_angles(q, NOMINAL, sign * approach) - q)
        assert np.all(moved <= bound)
    assert bound[:, 1:].min() > 0.0
