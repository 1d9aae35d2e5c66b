"""Rigid-body fit against known transforms, and the tracker <-> base frame convention."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from katanad.drivers.tracker.errors import FitResidualError, MarkerMissingError
from katanad.drivers.tracker.rigid import (
    DEFAULT_GEOMETRY,
    MarkerGeometry,
    fit_rigid_body,
    fit_tool_pose,
    kabsch,
)
from katanad.drivers.tracker.transform import (
    PAPER_BASE,
    BaseTransform,
    base_to_tracker,
    identify_base_transform,
    rotation_to_base,
    rotation_to_tracker,
    tracker_to_base,
)
from katanad.kinematics.forward import forward_kinematics


def place(rotations: np.ndarray, translations: np.ndarray, geometry: MarkerGeometry) -> np.ndarray:
    """Markers (N, M, 3) of a tool at the given poses."""
    placed: np.ndarray = np.einsum("nij,mj->nmi", rotations, geometry.points)
    placed += translations[:, None, :]
    return placed


def test_default_geometry_is_three_markers_about_50_mm_apart_centred_on_the_tool_point() -> None:
    points = DEFAULT_GEOMETRY.points
    sides = [np.linalg.norm(points[i] - points[j]) for i, j in ((0, 1), (1, 2), (0, 2))]
    assert DEFAULT_GEOMETRY.count == 3
    assert sides == pytest.approx([51.96] * 3, abs=0.01)
    np.testing.assert_allclose(points.mean(axis=0), 0.0, atol=1e-12)


def test_fit_recovers_known_transforms_of_many_frames_at_once() -> None:
    rng = np.random.default_rng(7)
    rotations = Rotation.random(500, random_state=3).as_matrix()
    translations = rng.uniform(-800, 800, (500, 3))
    geometry = MarkerGeometry(np.array([[10.0, 0, 5], [-30, 40, 0], [25, 35, -20], [0, -45, 10]]))
    fit = fit_rigid_body(place(rotations, translations, geometry), geometry)
    np.testing.assert_allclose(fit.rotation, rotations, atol=1e-12)
    np.testing.assert_allclose(fit.translation, translations, atol=1e-9)
    assert np.all(fit.rms < 1e-9)
    np.testing.assert_allclose(np.linalg.det(fit.rotation), 1.0)


def test_noisy_fit_is_a_proper_rotation_with_the_expected_residual() -> None:
    rng = np.random.default_rng(11)
    n, sigma = 2000, 0.01
    rotations = Rotation.random(n, random_state=5).as_matrix()
    translations = rng.uniform(-500, 500, (n, 3))
    markers = place(rotations, translations, DEFAULT_GEOMETRY)
    fit = fit_rigid_body(markers + rng.normal(0, sigma, markers.shape))
    np.testing.assert_allclose(np.linalg.det(fit.rotation), 1.0)
    # Centred geometry: the tool point is the marker centroid, noise sigma / sqrt(3) per axis.
    error = fit.translation - translations
    assert error.std(axis=0) == pytest.approx([sigma / np.sqrt(3)] * 3, rel=0.1)
    # 3 markers x 3 axes = 9 measurements, 6 pose parameters: E[rms^2] = 3 sigma^2 / 3.
    assert np.sqrt(np.mean(fit.rms**2)) == pytest.approx(sigma, rel=0.1)


def test_frames_with_a_missing_marker_give_nan_not_a_fit_to_fewer_points() -> None:
    rotations = Rotation.random(3, random_state=1).as_matrix()
    markers = place(rotations, np.zeros((3, 3)), DEFAULT_GEOMETRY)
    markers[1, 2] = np.nan
    fit = fit_rigid_body(markers)
    assert np.isnan(fit.rms[1]) and np.all(np.isnan(fit.rotation[1]))
    np.testing.assert_allclose(fit.rotation[[0, 2]], rotations[[0, 2]], atol=1e-12)


def test_single_frame_rejections_are_typed_and_clear() -> None:
    rotation = Rotation.from_euler("xyz", [10, 20, 30], degrees=True).as_matrix()
    markers = place(rotation[None], np.array([[100.0, 200.0, 300.0]]), DEFAULT_GEOMETRY)[0]
    got_rotation, position, rms = fit_tool_pose(markers)
    np.testing.assert_allclose(got_rotation, rotation, atol=1e-12)
    np.testing.assert_allclose(position, [100.0, 200.0, 300.0], atol=1e-9)
    assert rms < 1e-9

    occluded = markers.copy()
    occluded[[0, 2]] = np.nan
    with pytest.raises(MarkerMissingError, match=r"marker\(s\) 0, 2 missing"):
        fit_tool_pose(occluded)

    bent = markers.copy()
    bent[1] += [0.0, 0.0, 1.0]  # one marker 1 mm off: the tool is not the configured one
    with pytest.raises(FitResidualError, match=r"RMS 0\.\d+ mm > 0\.1 mm"):
        fit_tool_pose(bent)
    assert 0.1 < fit_tool_pose(bent, max_rms_mm=1.0)[2] < 1.0


def test_geometry_must_fix_a_rotation() -> None:
    with pytest.raises(ValueError, match="collinear"):
        MarkerGeometry(np.array([[0.0, 0, 0], [10, 0, 0], [20, 0, 0]]))
    with pytest.raises(ValueError, match="M >= 3"):
        MarkerGeometry(np.array([[0.0, 0, 0], [10, 0, 0]]))
    with pytest.raises(ValueError, match="\\(N, 3, 3\\)"):
        fit_rigid_body(np.zeros((2, 4, 3)))


def test_paper_base_worked_example() -> None:
    tool_q0 = forward_kinematics(np.zeros((1, 5))).position[0]
    np.testing.assert_allclose(tool_q0, [329.0, -200.0, 147.3], atol=1e-9)
    in_tracker = base_to_tracker(tool_q0, PAPER_BASE)
    np.testing.assert_allclose(in_tracker, [384.0, -145.0, 348.8], atol=1e-9)
    np.testing.assert_allclose(tracker_to_base(in_tracker, PAPER_BASE), tool_q0, atol=1e-9)


def test_rotated_base_worked_example_and_round_trips() -> None:
    rz90 = Rotation.from_euler("z", 90, degrees=True).as_matrix()
    transform = BaseTransform(np.array([100.0, 0.0, 0.0]), rz90)
    np.testing.assert_allclose(base_to_tracker(np.array([10.0, 0, 0]), transform), [100, 10, 0])

    rng = np.random.default_rng(2)
    transform = BaseTransform(rng.normal(size=3) * 100, Rotation.random(random_state=4).as_matrix())
    points = rng.normal(size=(4, 6, 3)) * 300
    back = tracker_to_base(base_to_tracker(points, transform), transform)
    np.testing.assert_allclose(back, points, atol=1e-9)
    rotations = Rotation.random(5, random_state=6).as_matrix()
    np.testing.assert_allclose(
        rotation_to_base(rotation_to_tracker(rotations, transform), transform),
        rotations,
        atol=1e-12,
    )
    with pytest.raises(ValueError, match="proper rotation"):
        BaseTransform(np.zeros(3), -np.eye(3))


def test_identify_base_transform_recovers_a_known_one() -> None:
    truth = BaseTransform(
        np.array([55.2, 54.7, 201.9]),
        Rotation.from_euler("xyz", [0.1, -0.2, 0.3], True).as_matrix(),
    )
    q = np.random.default_rng(3).uniform(-60, 60, (30, 5))
    base_points = forward_kinematics(q).position
    found = identify_base_transform(base_to_tracker(base_points, truth), base_points)
    np.testing.assert_allclose(found.translation, truth.translation, atol=1e-9)
    np.testing.assert_allclose(found.rotation, truth.rotation, atol=1e-12)
    with pytest.raises(ValueError, match="three"):
        identify_base_transform(base_points[:2], base_points[:2])


def test_kabsch_handles_a_near_reflection_case() -> None:
    # Coplanar points: the SVD solution could be a reflection; it must stay a rotation.
    source = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]]) * 50
    rotation = Rotation.from_euler("x", 180, degrees=True).as_matrix()
    fit = kabsch(source, (source @ rotation.T)[None])
    np.testing.assert_allclose(fit.rotation[0], rotation, atol=1e-12)
    assert np.linalg.det(fit.rotation[0]) == pytest.approx(1.0)
