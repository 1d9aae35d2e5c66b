"""Plan validation, the generated key reference, and `katanad poses`."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import yaml
from cli import run_katanad

from katanad.arm.coding import STOCK_LIMITS_DEG
from katanad.campaign.measurements import plan_loads
from katanad.campaign.poses import plan_poses
from katanad.errors import InputError
from katanad.interchange.csv import read_joint_angles
from katanad.plan import SCHEMA, load_plan, reference, validate
from katanad.progress import Throttled

ROOT = Path(__file__).resolve().parents[1]
PLANS = ROOT / "config" / "plans"


def test_shipped_plans_are_valid() -> None:
    demo = load_plan(PLANS / "demo.yaml")
    assert demo.robot == "katana-emu"
    assert demo.bus.kind == "emulator"
    assert demo.bus.truth is not None and Path(demo.bus.truth).is_file()  # beside the plan
    lab = load_plan(PLANS / "lab-katana450.yaml")
    assert lab.bus.interface == "socketcan"
    assert lab.zenoh.multicast_scouting is False
    kni = load_plan(PLANS / "lab-katana450-kni.yaml")
    assert (kni.bus.kind, kni.bus.tcp_port(), kni.bus.config) == (
        "kni",
        5566,
        "/etc/katanad/katana6M90A_G.cfg",
    )
    demo_kni = load_plan(PLANS / "demo-kni.yaml")
    assert demo_kni.bus.speaks_kni() and demo_kni.bus.kind == "emulator"


def test_a_kni_plan_names_its_configuration_and_its_controller() -> None:
    with pytest.raises(InputError, match=r"bus\.config: expected the arm's KNI configuration"):
        validate({"bus": {"kind": "kni", "host": "127.0.0.1"}})
    with pytest.raises(InputError, match=r"bus\.host: expected the controller's address"):
        validate({"bus": {"kind": "kni", "config": "arm.cfg"}})
    serial = validate({"bus": {"kind": "kni", "device": "/dev/ttyS0", "config": "arm.cfg"}})
    assert serial.bus.baudrate == 57600


def test_defaults_fill_every_key() -> None:
    plan = validate({})
    assert {k.name for k in SCHEMA[""]} == {"robot"}
    for section, keys in SCHEMA.items():
        if section:
            assert set(getattr(plan, section).document()) == {k.name for k in keys}
    assert plan.poses.count == 118
    assert plan.tracker.base_translation_mm == (55.0, 55.0, 201.5)


def test_a_plan_is_typed_frozen_and_its_document_is_valid_input_again() -> None:
    plan = validate({"robot": "katana-x", "motion": {"velocity_deg_s": [10, 20, 30, 40, 50]}})
    assert plan.motion.velocity_deg_s == (10.0, 20.0, 30.0, 40.0, 50.0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        plan.motion.settle_s = 3.0  # type: ignore[misc]
    doc = plan.document()
    assert doc["motion"]["velocity_deg_s"] == [10.0, 20.0, 30.0, 40.0, 50.0]  # YAML-ready lists
    assert validate(yaml.safe_load(yaml.safe_dump(doc))) == plan


def test_key_reference_is_up_to_date() -> None:
    assert reference() in (PLANS / "README.md").read_text(encoding="utf-8")


@pytest.mark.parametrize(
    ("doc", "message"),
    [
        ({"poses": {"count": "abc"}}, 'poses.count: expected an integer in [20, 1000], got "abc"'),
        ({"poses": {"count": 5}}, "poses.count: expected an integer in [20, 1000], got 5"),
        ({"poses": {"cout": 118}}, "poses.cout: unknown key"),
        ({"posse": {}}, "posse: unknown key"),
        (
            {"bus": {"kind": "ethercat"}},
            'bus.kind: expected one of emulator, can, kni, got "ethercat"',
        ),
        (
            {"motion": {"velocity_deg_s": [10, 10, 10]}},
            "motion.velocity_deg_s: expected a number in (0, 180] or a list of 5",
        ),
        (
            {"tracker": {"markers_mm": [[0, 0, 0], [1, 0, 0]]}},
            "tracker.markers_mm: expected a list of 3 or more points",
        ),
        (
            {"calibration": {"parameters": ["theta2", "thetta3"]}},
            "calibration.parameters: expected paper, all, or a list",
        ),
        (
            {"sampling": {"frames": 5, "min_frames": 10}},
            "sampling.min_frames: expected at most sampling.frames (5), got 10",
        ),
        (
            {"poses": {"generator": "list"}},
            "poses.file: expected a CSV path when poses.generator is list",
        ),
        (
            {"bus": {"kind": "can", "interface": "udp_multicast"}},
            "bus.interface: udp_multicast leaves this machine",
        ),
        (
            {"zenoh": {"listen": "tcp/127.0.0.1:7447"}},
            "zenoh.listen: expected a list of zenoh endpoints",
        ),
        (
            {"write_back": {"mode": True}},
            "write_back.mode: expected one of off, dry-run, apply, got true",
        ),
        ([1, 2], "expected a mapping of sections"),
    ],
)
def test_bad_plans_name_the_key_and_the_expectation(doc: object, message: str) -> None:
    with pytest.raises(InputError) as caught:
        validate(doc, "plan.yaml")
    assert message in str(caught.value)
    assert str(caught.value).startswith("plan.yaml: ")


def test_poses_command_prints_the_plan_and_writes_csv(tmp_path: Path) -> None:
    csv = tmp_path / "poses.csv"
    done = run_katanad("poses", str(PLANS / "demo.yaml"), "--csv", str(csv))
    assert done.returncode == 0, done.stderr
    assert "poses: 118" in done.stdout and "cube: side" in done.stdout
    q = read_joint_angles(csv, STOCK_LIMITS_DEG)
    assert q.shape == (118, 5)
    assert np.all(np.abs(np.diff(q, axis=0)) >= 2.0)  # every step changes all five joints


def test_poses_command_refuses_a_bad_plan(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump({"poses": {"count": "abc"}}), encoding="utf-8")
    done = run_katanad("poses", str(bad), timeout=60)
    assert done.returncode == 2
    assert 'poses.count: expected an integer in [20, 1000], got "abc"' in done.stderr
    assert "Traceback" not in done.stderr


def test_sequencing_beats_the_generated_order_and_changes_every_joint() -> None:
    poses = plan_poses(validate({"poses": {"count": 60, "seed": 3}}), STOCK_LIMITS_DEG)
    steps = np.abs(np.diff(poses.q_deg, axis=0))
    assert steps.min() >= 2.0
    assert poses.sequence.total_s < poses.sequence.unordered_s
    assert sorted(poses.sequence.order.tolist()) == list(range(60))


def test_optimal_poses_are_better_conditioned_than_random_ones() -> None:
    cube = plan_poses(validate({"poses": {"count": 40, "seed": 2}}), STOCK_LIMITS_DEG)
    optimal = plan_poses(
        validate({"poses": {"generator": "optimal", "count": 40, "candidates": 300, "seed": 2}}),
        STOCK_LIMITS_DEG,
    )
    assert optimal.identifiability.condition < cube.identifiability.condition
    assert (
        optimal.identifiability.observability()["O1"] > cube.identifiability.observability()["O1"]
    )


@pytest.mark.parametrize("robot", ["*", "katana/*", "a b", "arm$", "", "-x", "x" * 65, 7])
def test_a_robot_id_that_would_be_a_wildcard_or_path_is_refused(robot: object) -> None:
    # katana/<robot>/... must be one concrete key: `*` would let one robot's queries match others.
    with pytest.raises(InputError, match="robot: expected a robot id"):
        validate({"robot": robot})


def test_pose_planning_tells_each_stage_and_how_far_it_is() -> None:
    told: list[str] = []
    plan_poses(
        validate({"poses": {"generator": "optimal", "count": 40, "candidates": 200, "seed": 2}}),
        STOCK_LIMITS_DEG,
        told.append,
    )
    assert told[:3] == [
        "finding the largest ISO 9283 cube",
        "generating 200 candidate poses in the cube",
        "choosing 40 of 200 candidates (DETMAX)",
    ]
    exchanges = [m for m in told if m.startswith("choosing 40 of 200 candidates (DETMAX): ")]
    assert exchanges and exchanges[0].endswith("1 exchanges (at most 500)")
    ordering = told[told.index("ordering 40 poses") + 1 :]
    assert ordering and all(m.startswith("ordering 40 poses: ") for m in ordering)
    done, total = map(int, ordering[-1].split(": ")[1].split(" paths")[0].split(" of "))
    assert done == total == len(ordering)


def test_progress_is_quiet_for_quick_work_then_once_a_second() -> None:
    now = [0.0]
    shown: list[str] = []
    line = Throttled(shown.append, clock=lambda: now[0])
    for t, message in [(0.5, "a"), (0.99, "b"), (1.0, "c"), (1.5, "d"), (2.1, "e"), (2.2, "f")]:
        now[0] = t
        line(message)
    assert shown == ["c", "e"]


def test_a_plan_built_in_code_has_the_values_a_plan_file_gets() -> None:
    from katanad.plan import Plan

    assert Plan() == validate({})  # defaults checked and normalised, e.g. one velocity per joint
    assert Plan().motion.velocity_deg_s == (30.0,) * 5


def test_gravity_is_a_unit_vector_down_unless_the_plan_tilts_it() -> None:
    assert validate({}).calibration.gravity == (0.0, 0.0, -1.0)
    tilted = validate({"calibration": {"gravity": [0.0, 0.5, -0.8660254]}})
    assert plan_loads(tilted).gravity == pytest.approx((0.0, 0.5, -0.8660254), abs=1e-6)
    with pytest.raises(InputError, match=r"calibration\.gravity: expected a unit vector .* 0\.5"):
        validate({"calibration": {"gravity": [0.0, 0.0, -0.5]}})
    with pytest.raises(InputError, match=r"calibration\.gravity: expected a list of 3 numbers"):
        validate({"calibration": {"gravity": [0.0, 0.0, -9.81]}})


def test_a_unidirectional_lead_in_stays_inside_the_joint_margin() -> None:
    with pytest.raises(InputError, match=r"motion\.final_approach_deg: expected less than"):
        validate(
            {
                "motion": {"final_approach": "unidirectional", "final_approach_deg": 6},
                "poses": {"joint_margin_deg": 5},
            }
        )
    assert validate({"motion": {"final_approach": "unidirectional"}}).motion.final_approach_deg == 2


def test_the_motion_time_estimate_counts_the_unidirectional_lead_ins() -> None:
    """Each pose reached by way of a point 2 deg below it: one more short move per pose, which
    the estimate adds (and ``katanad poses`` prints) on top of the same order's straight moves."""
    from katanad.campaign.poses import describe
    from katanad.poses.sequence import move_time

    doc = {"poses": {"count": 40, "seed": 3}}
    free = plan_poses(validate(doc), STOCK_LIMITS_DEG).sequence
    plan = validate(doc | {"motion": {"final_approach": "unidirectional"}})
    poses = plan_poses(plan, STOCK_LIMITS_DEG)
    s = poses.sequence
    assert free.lead_in_s == 0.0
    one_lead_in = float(move_time(np.full(5, 2.0), plan.motion.profile()))
    # 39 steps, each a lead-in more; the long move to the point below a pose is a little
    # longer or shorter than straight to it, never by as much as the lead-in itself
    assert 0.0 < s.lead_in_s < 2 * 39 * one_lead_in
    assert s.lead_in_s > 0.5 * 39 * one_lead_in
    assert s.total_s > free.total_s
    assert f"lead-ins add {s.lead_in_s:.0f} s" in describe(poses)


def test_a_pose_is_commandable_only_if_compensation_and_lead_in_stay_inside_the_limits() -> None:
    from katanad.campaign.hardware import commandable

    plan = validate(
        {
            "motion": {"final_approach": "unidirectional", "final_approach_deg": 1.5},
            "poses": {"joint_margin_deg": 2},
        }
    )
    near_low = np.array([STOCK_LIMITS_DEG[:, 0] + 2.0])  # on the margin: the lead-in fits
    near_high = np.array([STOCK_LIMITS_DEG[:, 1] - 2.0])
    assert (
        commandable(plan, STOCK_LIMITS_DEG, near_low)[0]
        and commandable(plan, STOCK_LIMITS_DEG, near_high)[0]
    )
    slack = np.array([0.0, 0.0, 0.6, 0.0, 0.0])  # joint 3 compensated by up to 0.6 deg
    assert not commandable(plan, STOCK_LIMITS_DEG, near_low, slack)[
        0
    ]  # 2 - 1.5 - 0.6 below the limit
    assert commandable(plan, STOCK_LIMITS_DEG, near_high, slack)[0]
    assert not commandable(plan, STOCK_LIMITS_DEG, near_high, slack * 4)[0]
    free = validate({"poses": {"joint_margin_deg": 2}})
    assert commandable(free, STOCK_LIMITS_DEG, near_low, slack)[0]  # no lead-in
