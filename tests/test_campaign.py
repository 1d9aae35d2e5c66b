"""Campaigns against the in-process emulator: sequencing, recording, write-back, resume."""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from campaign_plans import small_plan

from katanad.campaign.hardware import connect
from katanad.campaign.runner import Campaign, prepare_directory
from katanad.errors import InputError
from katanad.recording.reader import read_recording


def test_campaign_measures_every_pose_changes_all_joints_and_writes_back(tmp_path: Path) -> None:
    plan = small_plan()
    with connect(plan) as hw:
        outcome = Campaign(plan, tmp_path / "c1", echo=lambda _: None).run(hw)
        stored = hw.arm.read_model()
    assert outcome.status == "done", outcome.message
    recording = read_recording(*sorted((tmp_path / "c1").glob("campaign-*.mcap")))
    poses = recording.poses
    assert [p["pose_index"] for p in poses] == list(range(40))
    q = np.array([p["q_deg"] for p in poses])
    assert np.all(np.abs(np.diff(q, axis=0)) >= 2.0)  # read back from the encoders
    assert outcome.written and outcome.result is not None
    np.testing.assert_allclose(
        stored.params, outcome.result.parameters, atol=1e-4
    )  # REAL32 in the arm
    writes = [m for m in recording.topic("/arm/parameters") if m["action"] == "write"]
    assert len(writes) == 1
    assert outcome.verification is not None
    assert outcome.verification.mean("new") < 0.5 * outcome.verification.mean("old")
    for name in (
        "report.md",
        "result.json",
        "errors.svg",
        "influence.svg",
        "params-before.yaml",
        "plan.yaml",
    ):
        assert (tmp_path / "c1" / name).is_file(), name


def test_dry_run_leaves_the_arm_as_it_was(tmp_path: Path) -> None:
    plan = small_plan(write_back={"mode": "dry-run"}, verification={"enabled": False})
    with connect(plan) as hw:
        before = hw.arm.read_model()
        outcome = Campaign(plan, tmp_path / "dry", echo=lambda _: None).run(hw)
        after = hw.arm.read_model()
    assert outcome.status == "done" and not outcome.written
    np.testing.assert_array_equal(after.params, before.params)
    events = read_recording(*sorted((tmp_path / "dry").glob("*.mcap"))).topic("/campaign/events")
    assert any(e["kind"] == "dry-run" and "would write" in e["message"] for e in events)


def test_stopped_campaign_resumes_without_measuring_done_poses_again(tmp_path: Path) -> None:
    plan = small_plan(verification={"enabled": False})
    stop = threading.Event()

    def stop_at_15(progress: dict[str, Any]) -> None:
        if progress["phase"] == "acquiring" and progress["pose"] == 15:
            stop.set()

    directory = tmp_path / "resumable"
    first = Campaign(plan, directory, stop=stop, progress=stop_at_15, echo=lambda _: None).run()
    assert first.status == "interrupted"
    assert first.poses_measured == 15
    second = Campaign.resume(directory, echo=lambda _: None).run()
    assert second.status == "done"
    segments = sorted(directory.glob("campaign-*.mcap"))
    assert [s.name for s in segments] == ["campaign-001.mcap", "campaign-002.mcap"]
    resumed = read_recording(segments[1]).topic("/campaign/poses")
    assert min(p["pose_index"] for p in resumed) == 15  # nothing measured twice
    assert len(read_recording(*segments).poses) == 40
    assert (
        second.result is not None
        and second.result.calibration_poses + second.result.validation["poses"] == 40
    )  # type: ignore[index]


def test_unwritable_output_is_refused_before_anything_moves(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    with pytest.raises(InputError, match="not writable"):
        prepare_directory(blocker / "campaign")


def test_a_can_plan_names_its_python_can_bus() -> None:
    from katanad.arm.backends import bus_config
    from katanad.plan import validate

    socketcand = bus_config(
        validate(
            {"bus": {"kind": "can", "interface": "socketcand", "host": "127.0.0.1", "port": 29536}}
        ).bus
    )
    assert (socketcand.interface, socketcand.channel, socketcand.bitrate) == (
        "socketcand",
        "can0",
        1_000_000,
    )
    assert socketcand.options == {"host": "127.0.0.1", "port": 29536}
    pcan = bus_config(
        validate(
            {
                "bus": {
                    "kind": "can",
                    "interface": "pcan",
                    "channel": "PCAN_USBBUS1",
                    "bitrate": 500_000,
                }
            }
        ).bus
    )
    assert (pcan.interface, pcan.channel, pcan.bitrate, dict(pcan.options)) == (
        "pcan",
        "PCAN_USBBUS1",
        500_000,
        {},
    )


def test_a_resume_whose_planned_poses_changed_is_refused_before_anything_moves(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A katanad whose pose planning or ordering changed since the campaign began would give
    its pose indices other poses: resuming would measure some twice and others never."""
    import dataclasses

    from katanad.campaign import runner

    plan = small_plan(verification={"enabled": False})
    stop = threading.Event()

    def stop_at_10(progress: dict[str, Any]) -> None:
        if progress["phase"] == "acquiring" and progress["pose"] == 10:
            stop.set()

    directory = tmp_path / "c"
    first = Campaign(plan, directory, stop=stop, progress=stop_at_10, echo=lambda _: None).run()
    assert first.status == "interrupted" and first.poses_measured == 10
    planned = runner.plan_poses

    def reordered(*args: Any, **kwargs: Any) -> Any:
        poses = planned(*args, **kwargs)
        return dataclasses.replace(poses, q_deg=poses.q_deg[::-1])

    monkeypatch.setattr(runner, "plan_poses", reordered)
    with pytest.raises(InputError, match=r"pose 0 was measured at .* but this katanad plans"):
        Campaign.resume(directory, echo=lambda _: None).run()
    assert [s.name for s in sorted(directory.glob("campaign-*.mcap"))] == ["campaign-001.mcap"]
    monkeypatch.setattr(runner, "plan_poses", planned)  # the katanad that started it resumes
    assert Campaign.resume(directory, echo=lambda _: None).run().status == "done"
