"""The numerical parts of the ISO 9283 pose accuracy and repeatability test: the five poses on a
diagonal plane of the test cube, one wrist orientation for all of them, AP and RP, the figure."""

from __future__ import annotations

import itertools
import math
import re
from pathlib import Path
from xml.etree import ElementTree

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from stock_arm import STOCK_WORKSPACE

from katanad.arm.coding import STOCK_LIMITS_DEG
from katanad.kinematics.forward import forward_kinematics, frame_origins
from katanad.kinematics.inverse import inverse_kinematics
from katanad.kinematics.model import (
    NOMINAL,
    PAPER_TABLE2,
    FloatArray,
    parameters_from_mapping,
)
from katanad.metrology import iso9283 as metrology
from katanad.plots import plot_iso9283
from katanad.poses.iso9283 import FLOOR_Z_MM, Cube, largest_cube
from katanad.poses.iso_test_poses import (
    PLANES,
    NoCommonOrientationError,
    common_orientation,
    common_orientation_cube,
    iso_poses,
)

CUBE = Cube(np.array([120.0, -150.0, -40.0]), 300.0)
#: The numbering of katanad's docstring, written out again: which end of each axis.
CORNERS = {
    "C1": ("x0", "y0", "z0"),
    "C2": ("x1", "y0", "z0"),
    "C3": ("x1", "y1", "z0"),
    "C4": ("x0", "y1", "z0"),
    "C5": ("x0", "y0", "z1"),
    "C6": ("x1", "y0", "z1"),
    "C7": ("x1", "y1", "z1"),
    "C8": ("x0", "y1", "z1"),
}
SIX_PLANES = (
    "C1-C2-C7-C8",
    "C3-C4-C5-C6",
    "C1-C4-C7-C6",
    "C2-C3-C8-C5",
    "C1-C5-C7-C3",
    "C2-C6-C8-C4",
)
TABLE2 = parameters_from_mapping(PAPER_TABLE2)


def corner(cube: Cube, name: str) -> FloatArray:
    x0, y0, z0 = (float(v) for v in cube.corner)
    ends = {"x0": x0, "x1": x0 + cube.side, "y0": y0, "y1": y0 + cube.side}
    ends |= {"z0": z0, "z1": z0 + cube.side}
    return np.array([ends[end] for end in CORNERS[name]])


def plane_corners(cube: Cube, plane: str) -> list[FloatArray]:
    return [corner(cube, name) for name in plane.split("-")]


# -- the five poses --------------------------------------------------------------------------


def test_the_module_offers_exactly_the_six_diagonal_planes() -> None:
    assert PLANES == SIX_PLANES
    for plane in SIX_PLANES:
        c = plane_corners(CUBE, plane)
        sides = [float(np.linalg.norm(c[(i + 1) % 4] - c[i])) for i in range(4)]
        # Round the rectangle: two cube edges, opposite each other, and two face diagonals.
        assert sorted(sides) == pytest.approx([CUBE.side] * 2 + [CUBE.side * math.sqrt(2)] * 2)
        assert sides[0] == pytest.approx(sides[2])
        assert float(np.dot(c[1] - c[0], c[3] - c[0])) == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize("plane", SIX_PLANES)
def test_p1_is_the_centroid_of_p2_to_p5_and_all_five_lie_in_the_plane(plane: str) -> None:
    poses = iso_poses(CUBE, plane)
    assert poses.names == ("P1", "P2", "P3", "P4", "P5")
    assert poses.plane == plane
    assert poses.positions_mm.shape == (5, 3)
    c = plane_corners(CUBE, plane)
    np.testing.assert_allclose(poses.corners_mm, np.array(c), atol=1e-12)
    np.testing.assert_allclose(poses.positions_mm[0], CUBE.corner + CUBE.side / 2, atol=1e-9)
    np.testing.assert_allclose(
        poses.positions_mm[0], poses.positions_mm[1:].mean(axis=0), atol=1e-9
    )
    # The plane through three of its corners: n . (p - c0) = 0.
    normal = np.cross(c[1] - c[0], c[2] - c[0])
    normal /= np.linalg.norm(normal)
    assert float(np.dot(normal, c[3] - c[0])) == pytest.approx(0.0, abs=1e-9)
    for position in poses.positions_mm:
        assert float(np.dot(normal, position - c[0])) == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize("plane", SIX_PLANES)
def test_each_corner_pose_is_a_tenth_of_its_diagonal_from_its_corner(plane: str) -> None:
    poses = iso_poses(CUBE, plane)
    c = plane_corners(CUBE, plane)
    diagonal = CUBE.side * math.sqrt(3)  # a diagonal plane's diagonals are the cube's
    for k in range(4):
        near, far = c[k], c[(k + 2) % 4]
        assert float(np.linalg.norm(far - near)) == pytest.approx(diagonal)
        position = poses.positions_mm[k + 1]
        assert float(np.linalg.norm(position - near)) == pytest.approx(0.1 * diagonal)
        assert float(np.linalg.norm(far - position)) == pytest.approx(0.9 * diagonal)


@pytest.mark.parametrize("plane", ["C1-C2-C3-C4", "C8-C7-C2-C1", "c1-c2-c7-c8", ""])
def test_an_unknown_plane_is_refused_naming_the_valid_ones(plane: str) -> None:
    with pytest.raises(ValueError, match="unknown ISO 9283 test plane") as error:
        iso_poses(CUBE, plane)
    for name in SIX_PLANES:
        assert name in str(error.value)


# -- one wrist orientation for all five -------------------------------------------------------


def test_the_largest_cube_of_the_default_workspace_has_no_common_orientation() -> None:
    # Its corners are each reachable in some orientation; the test poses near them share none.
    limits = STOCK_WORKSPACE
    poses = iso_poses(largest_cube(limits))
    with pytest.raises(NoCommonOrientationError, match="P2: ") as error:
        common_orientation(poses.positions_mm, NOMINAL, limits)
    assert isinstance(error.value, ValueError)
    assert "smaller cube" in str(error.value)


def _worst_to_limits(q: FloatArray) -> float:
    return float(np.min(np.minimum(q - STOCK_LIMITS_DEG[:, 0], STOCK_LIMITS_DEG[:, 1] - q)))


@pytest.mark.parametrize("params", [NOMINAL, TABLE2], ids=["nominal", "table2"])
def test_the_common_orientation_reaches_all_five_poses_of_the_shrunk_largest_cube(
    params: FloatArray,
) -> None:
    limits = STOCK_WORKSPACE
    largest = largest_cube(limits)
    cube = common_orientation_cube(largest, params, limits)
    np.testing.assert_allclose(cube.centre, largest.centre, atol=1e-9)
    assert 0.0 < cube.side < largest.side
    poses = iso_poses(cube)
    pitch, roll = common_orientation(poses.positions_mm, params, limits)
    assert pitch in limits.pitch_grid_deg
    assert roll in limits.roll_grid_deg

    solved = inverse_kinematics(
        poses.positions_mm,
        pitch,
        roll,
        params,
        margin_deg=limits.joint_margin_deg,
        limits_deg=STOCK_LIMITS_DEG,
    )
    assert solved.ok.all()
    assert _worst_to_limits(solved.q) >= limits.joint_margin_deg
    tool = forward_kinematics(solved.q, params)
    np.testing.assert_allclose(tool.position, poses.positions_mm, rtol=0, atol=1e-6)

    floor = FLOOR_Z_MM + limits.floor_clearance_mm
    assert np.all(frame_origins(solved.q, params)[:, 3:, 2] > floor)

    # The rule: no grid orientation reaching all five (forearm, wrist and tool point above the
    # table) keeps its worst joint further inside its limits.
    chosen = _worst_to_limits(solved.q)
    qualifying = 0
    for p, r in itertools.product(limits.pitch_grid_deg, limits.roll_grid_deg):
        other = inverse_kinematics(
            poses.positions_mm,
            p,
            r,
            params,
            margin_deg=limits.joint_margin_deg,
            limits_deg=STOCK_LIMITS_DEG,
        )
        if other.ok.all() and np.all(frame_origins(other.q, params)[:, 3:, 2] > floor):
            qualifying += 1
            assert _worst_to_limits(other.q) <= chosen + 1e-6
    assert qualifying >= 1

    # And the cube is the largest of the scales tried: the next step up has no such orientation.
    bigger_side = cube.side + 0.025 * largest.side
    bigger = Cube(largest.centre - bigger_side / 2, bigger_side)
    with pytest.raises(NoCommonOrientationError):
        common_orientation(iso_poses(bigger).positions_mm, params, limits)


# -- orientation angles -----------------------------------------------------------------------


def test_abc_angles_round_trip_and_agree_with_scipy() -> None:
    rng = np.random.default_rng(3)
    abc = np.column_stack(
        [rng.uniform(-179, 179, 200), rng.uniform(-89, 89, 200), rng.uniform(-179, 179, 200)]
    )
    matrices = metrology.rotation_from_abc(abc)
    np.testing.assert_allclose(
        matrices, Rotation.from_euler("xyz", abc, degrees=True).as_matrix(), atol=1e-12
    )
    np.testing.assert_allclose(metrology.abc_deg(matrices), abc, atol=1e-9)

    random = Rotation.random(200, rng=rng).as_matrix()
    np.testing.assert_allclose(
        metrology.abc_deg(random),
        Rotation.from_matrix(random).as_euler("xyz", degrees=True),
        atol=1e-9,
    )
    # Vectorised over any leading shape.
    assert metrology.abc_deg(random.reshape(10, 20, 3, 3)).shape == (10, 20, 3)
    assert metrology.rotation_from_abc(abc.reshape(4, 50, 3)).shape == (4, 50, 3, 3)


@pytest.mark.parametrize("b", [90.0, -90.0])
def test_abc_angles_at_gimbal_lock_still_give_the_rotation(b: float) -> None:
    matrix = metrology.rotation_from_abc(np.array([30.0, b, -50.0]))
    angles = metrology.abc_deg(matrix)
    assert angles[1] == pytest.approx(b)
    assert angles[2] == 0.0
    np.testing.assert_allclose(metrology.rotation_from_abc(angles), matrix, atol=1e-9)


def test_angle_differences_wrap_into_the_half_open_interval() -> None:
    wrapped = metrology.wrap_half_open(np.array([180.0, -180.0, 190.0, -190.0, 540.0, 0.0]))
    np.testing.assert_allclose(wrapped, [180.0, 180.0, -170.0, 170.0, 180.0, 0.0])


# -- AP and RP --------------------------------------------------------------------------------


def _by_hand(
    commanded: FloatArray, commanded_abc: FloatArray, attained: FloatArray, attained_abc: FloatArray
) -> dict[str, float]:
    """ISO 9283 §7.2.1 and §7.2.2 in plain loops."""
    n = len(attained)
    g = [sum(float(attained[j][i]) for j in range(n)) / n for i in range(3)]
    ap = math.sqrt(sum((g[i] - float(commanded[i])) ** 2 for i in range(3)))
    lengths = [
        math.sqrt(sum((float(attained[j][i]) - g[i]) ** 2 for i in range(3))) for j in range(n)
    ]
    mean_l = sum(lengths) / n
    s_l = math.sqrt(sum((x - mean_l) ** 2 for x in lengths) / (n - 1))
    out = {"AP_mm": ap, "RP_mm": mean_l + 3 * s_l}
    for i, axis in enumerate("abc"):
        diffs = []
        for j in range(n):
            d = float(attained_abc[j][i]) - float(commanded_abc[i])
            while d > 180.0:
                d -= 360.0
            while d <= -180.0:
                d += 360.0
            diffs.append(d)
        mean_d = sum(diffs) / n
        out[f"AP_{axis}_deg"] = mean_d
        out[f"RP_{axis}_deg"] = 3 * math.sqrt(sum((d - mean_d) ** 2 for d in diffs) / (n - 1))
    return out


@pytest.mark.parametrize("seed", range(5))
def test_ap_and_rp_match_an_independent_computation_on_random_data(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 40))
    commanded = rng.uniform(-400, 400, 3)
    commanded_abc = rng.uniform(-180, 180, 3)
    attained = commanded + rng.normal(0.5, 0.2, 3) + rng.normal(0, 0.05, (n, 3))
    attained_abc = commanded_abc + rng.normal(0, 0.3, (n, 3)) + rng.choice([-360, 0, 360], (n, 3))
    result = metrology.characteristics(commanded, commanded_abc, attained, attained_abc)
    expected = _by_hand(commanded, commanded_abc, attained, attained_abc)
    for key, value in expected.items():
        assert getattr(result, key) == pytest.approx(value, rel=1e-9, abs=1e-12), key
    assert result.cycles == n
    np.testing.assert_allclose(result.barycentre_mm, attained.mean(axis=0))
    np.testing.assert_array_equal(result.commanded_mm, commanded)


def test_a_hand_worked_case() -> None:
    # Attained at exactly +-d along x about a point offset (0.3, -0.4, 0) from the commanded one:
    # AP = 0.5, every l_j = d, S_l = 0, so RP = d. Angles: a at +0.1 +- 0.02 deg.
    d = 0.05
    commanded = np.array([100.0, 200.0, 300.0])
    centre = commanded + np.array([0.3, -0.4, 0.0])
    along_x = np.array([d, 0.0, 0.0])
    attained = np.array([centre + along_x, centre - along_x] * 3)
    commanded_abc = np.array([10.0, 20.0, 30.0])
    a_only = np.array([1.0, 0.0, 0.0])
    attained_abc = np.array([commanded_abc + 0.12 * a_only, commanded_abc + 0.08 * a_only] * 3)
    result = metrology.characteristics(commanded, commanded_abc, attained, attained_abc)
    assert result.AP_mm == pytest.approx(0.5)
    assert result.RP_mm == pytest.approx(d)
    np.testing.assert_allclose(result.barycentre_mm, centre)
    assert result.AP_a_deg == pytest.approx(0.1)
    assert result.RP_a_deg == pytest.approx(3 * 0.02 * math.sqrt(6 / 5))
    assert (result.AP_b_deg, result.AP_c_deg, result.RP_b_deg, result.RP_c_deg) == (0, 0, 0, 0)
    assert result.cycles == 6


def test_orientation_accuracy_wraps_across_180_degrees() -> None:
    # Commanded c = 179.9; attained at 179.7 and -179.9: the differences are -0.2 and +0.2.
    commanded = np.zeros(3)
    commanded_abc = np.array([-180.0, 0.0, 179.9])
    attained = np.array([[0.1, 0, 0], [-0.1, 0, 0]])
    attained_abc = np.array([[179.9, 0.0, 179.7], [-179.7, 0.0, -179.9]])
    result = metrology.characteristics(commanded, commanded_abc, attained, attained_abc)
    assert result.AP_c_deg == pytest.approx(0.0, abs=1e-9)
    assert result.RP_c_deg == pytest.approx(3 * 0.2 * math.sqrt(2))
    # a: -180 commanded, attained -0.1 and +0.3 from it across the cut.
    assert result.AP_a_deg == pytest.approx(0.1)
    assert result.RP_a_deg == pytest.approx(3 * 0.2 * math.sqrt(2))


@pytest.mark.parametrize("n", [0, 1])
def test_fewer_than_two_cycles_are_refused(n: int) -> None:
    with pytest.raises(ValueError, match="ISO 9283 needs at least 2 cycles"):
        metrology.characteristics(np.zeros(3), np.zeros(3), np.zeros((n, 3)), np.zeros((n, 3)))


def test_mismatched_shapes_are_refused() -> None:
    with pytest.raises(ValueError, match="attained_abc_deg"):
        metrology.characteristics(np.zeros(3), np.zeros(3), np.zeros((4, 3)), np.zeros((3, 3)))


def _five_pose_test(
    n: int, seed: int = 0
) -> tuple[tuple[str, ...], FloatArray, FloatArray, FloatArray, FloatArray]:
    rng = np.random.default_rng(seed)
    poses = iso_poses(CUBE)
    commanded_abc = rng.uniform(-180, 180, (5, 3))
    attained = poses.positions_mm + rng.normal(0.3, 0.05, (n, 5, 3))
    attained_abc = commanded_abc + rng.normal(0, 0.1, (n, 5, 3))
    return poses.names, poses.positions_mm, commanded_abc, attained, attained_abc


def test_the_five_pose_test_gives_each_pose_its_own_characteristics() -> None:
    names, commanded, commanded_abc, attained, attained_abc = _five_pose_test(30)
    result = metrology.iso_characteristics(names, commanded, commanded_abc, attained, attained_abc)
    assert list(result) == ["P1", "P2", "P3", "P4", "P5"]
    for i, name in enumerate(names):
        alone = metrology.characteristics(
            commanded[i], commanded_abc[i], attained[:, i], attained_abc[:, i]
        )
        assert result[name].to_json() == alone.to_json()


def test_the_json_carries_exactly_the_iso_characteristics() -> None:
    names, commanded, commanded_abc, attained, attained_abc = _five_pose_test(10)
    result = metrology.iso_characteristics(names, commanded, commanded_abc, attained, attained_abc)
    document = result["P3"].to_json()
    assert set(document) == {
        "commanded_mm",
        "barycentre_mm",
        "AP_mm",
        "AP_a_deg",
        "AP_b_deg",
        "AP_c_deg",
        "RP_mm",
        "RP_a_deg",
        "RP_b_deg",
        "RP_c_deg",
        "cycles",
    }
    assert document["commanded_mm"] == commanded[2].tolist()
    assert document["cycles"] == 10
    assert all(type(v) is float for k, v in document.items() if k.startswith(("AP_", "RP_")))
    assert all(type(v) is float for v in document["barycentre_mm"])  # type: ignore[union-attr]


SVG = "{http://www.w3.org/2000/svg}"


# -- the figure -------------------------------------------------------------------------------


def test_the_plot_draws_each_pose_s_ap_arrow_and_rp_circle_to_one_scale(tmp_path: Path) -> None:
    names, commanded, commanded_abc, attained, attained_abc = _five_pose_test(30)
    result = metrology.iso_characteristics(names, commanded, commanded_abc, attained, attained_abc)
    path = tmp_path / "iso9283.svg"
    plot_iso9283(
        path,
        result,
        {name: attained[:, i] for i, name in enumerate(names)},
        "ISO 9283 on the emulator, 30 cycles",
    )
    axes = ElementTree.parse(path).getroot().findall(f"{SVG}g[@class='axes']")
    assert [a.get("data-title", "").split("\n")[0] for a in axes] == [
        f"{name} {view}" for name in names for view in ("top view", "side view")
    ]
    for a, (name, view) in zip(axes, [(n, v) for n in names for v in (0, 1)], strict=True):
        pose = result[name]
        (cloud,) = a.findall(f"{SVG}g[@data-label='attained']")
        assert len(cloud) == 30
        # One scale on both axes: the RP circle's radius against the AP arrow's length in
        # pixels is RP against the barycentre's offset seen in this view (x-y, then x-z).
        (circle,) = a.findall(f"{SVG}circle[@class='circle']")
        (arrow,) = a.findall(f"{SVG}path[@class='arrow']")
        xa, ya, xb, yb = map(float, re.findall(r"-?[\d.]+", arrow.get("d", ""))[:4])
        offset = (pose.barycentre_mm - pose.commanded_mm)[[0, 1 + view]]
        assert float(circle.get("r", "")) / np.hypot(xb - xa, yb - ya) == pytest.approx(
            pose.RP_mm / np.hypot(*offset), rel=0.02
        )
