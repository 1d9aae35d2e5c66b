"""Every payload builder's output conforms to its JSON Schema, built from what the emulated arm and
tracker really deliver; the pose record reads back what it writes and names a bad field."""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import jsonschema
import numpy as np
import pytest
from campaign_plans import small_plan

from katanad import payloads
from katanad.campaign.hardware import Hardware, connect
from katanad.campaign.measurements import measurements_from_recording
from katanad.drivers.tracker import SamplingCriteria, TrackerFrame, collect_frames, summarise_frames
from katanad.errors import InputError
from katanad.recording.pose_record import SCHEMA, PoseRecord
from katanad.recording.reader import read_recording
from katanad.recording.writer import CampaignRecorder, schema_text
from katanad.service.config import validate as validate_config
from katanad.service.status import arm_status, campaign_status, tracker_ok, tracker_status


def conforms(payload: object, schema: str) -> None:
    jsonschema.validate(json.loads(json.dumps(payload)), json.loads(schema_text(schema)))


@pytest.fixture(scope="module")
def hw() -> Iterator[Hardware]:
    with connect(small_plan()) as connected:
        yield connected


@pytest.fixture(scope="module")
def frames(hw: Hardware) -> list[TrackerFrame]:
    return collect_frames(hw.tracker, 10, 5.0)


def test_joint_state_and_tracker_frames_conform(hw: Hardware, frames: list[TrackerFrame]) -> None:
    conforms(payloads.joint_state(hw.arm.read_positions()), "katanad.JointState")
    out = payloads.tracker_frames(frames)
    assert len(out) == len(frames) and any(f["valid"] for f in out)
    for message in out:
        conforms(message, "katanad.TrackerFrame")
    invalid = TrackerFrame(7, 1.0, valid=False, reason="tool missing")
    conforms(payloads.tracker_frames([invalid])[0], "katanad.TrackerFrame")


def test_the_tracker_quaternion_goes_out_as_the_tracker_sent_it(frames: list[TrackerFrame]) -> None:
    # NDI (the plan's default tracker protocol) sends a quaternion: passed on unconverted.
    sent = [f for f in frames if f.valid]
    assert sent and all(f.quaternion is not None for f in sent)
    out = [m["pose"]["quaternion"] for m in payloads.tracker_frames(sent)]
    assert out == [f.quaternion.tolist() for f in sent if f.quaternion is not None]
    # A marker fit has only its matrix: the quaternion is derived from it (the same rotation).
    fitted = TrackerFrame(1, 2.0, True, sent[0].position, sent[0].rotation, 0.1)
    derived = np.array(payloads.tracker_frames([fitted])[0]["pose"]["quaternion"])
    wire = np.asarray(sent[0].quaternion) / np.linalg.norm(np.asarray(sent[0].quaternion))
    assert min(np.abs(derived - wire).max(), np.abs(derived + wire).max()) < 1e-9


def test_campaign_payloads_conform(hw: Hardware, frames: list[TrackerFrame]) -> None:
    event = payloads.campaign_event("pose-skipped", "pose 3: too few frames", 3, "katana-test-1")
    conforms(event, "katanad.CampaignEvent")
    refused = payloads.campaign_event("refused", "control/start: no plan", stamp=12.5)
    conforms(refused, "katanad.CampaignEvent")
    assert "campaign_id" not in refused and refused["stamp"] == 12.5
    progress = payloads.campaign_progress("katana-test-1", "acquiring", 3, 40, 1.23456, 7.89, None)
    conforms(progress, "katanad.CampaignProgress")
    assert progress["elapsed_s"] == 1.235 and progress["eta_s"] == 7.9
    state = hw.arm.read_positions()
    sample = summarise_frames(frames, hw.base, SamplingCriteria(frames=len(frames)))
    verification = payloads.verification_pose(
        "new", 4, np.array([300.0, 0.0, 200.0]), state, sample.position, 0.12
    )
    conforms(verification, "katanad.VerificationPose")
    stored = hw.arm.read_model()
    conforms(payloads.arm_parameters("read", stored), "katanad.ArmParameters")
    conforms(payloads.frame_transform(sample), "foxglove.FrameTransform")
    record = PoseRecord.measured(5, state, sample, "valid")
    conforms(record.to_json(), SCHEMA)


def test_service_status_conforms(hw: Hardware, frames: list[TrackerFrame]) -> None:
    config = validate_config({"robot": "katana-test", "bus": {"kind": "emulator"}})
    joints = (0.0, payloads.joint_state(hw.arm.read_positions()))
    tracker = tracker_status(tracker_ok(frames[-1]), config, now=time.monotonic())
    status = payloads.service_status(
        robot="katana-test",
        state="idle",
        uptime_s=3.5,
        bus_kind="emulator",
        bus_at="in-process arm emulator",
        bus_error=None,
        heartbeats=hw.arm.heartbeats(),
        heartbeat_limit_s=10.0,
        arm=arm_status(joints, hw.arm.read_positions(), 1.0),
        tracker=tracker,
        model=hw.arm.read_model(),
        campaign=campaign_status(None, None),
        control_enabled=True,
        data_directory="/var/lib/katanad",
    )
    conforms(status, "katanad.ServiceStatus")
    assert status["bus"]["connected_nodes"] == [1, 2, 3, 4, 5, 6]
    assert status["arm"]["quick_stop"] is False and status["arm"]["age_s"] == 1.0
    assert status["tracker"]["at"] == "ndi, in-process tracker emulator"


def test_control_replies_conform() -> None:
    accepted = payloads.control_accepted("katana-1", directory="/d/katana-1", notes=["bus: x"])
    conforms(accepted, "katanad.ControlReply")
    conforms(payloads.control_accepted("katana-1", message="aborting"), "katanad.ControlReply")
    refused = payloads.control_refused("campaign katana-1 is running", 1, "katana-1")
    conforms(refused, "katanad.ControlReply")
    assert list(refused) == ["ok", "error", "campaign_id", "exit_code"]
    with pytest.raises(jsonschema.ValidationError):  # the schema rejects a refusal without why
        conforms(payloads.control_refused("", 1), "katanad.ControlReply")


def test_a_pose_record_reads_back_what_it_wrote(tmp_path: Path, hw: Hardware) -> None:
    frames = collect_frames(hw.tracker, 10, 5.0)
    sample = summarise_frames(frames, hw.base, SamplingCriteria(frames=len(frames)))
    records = [PoseRecord.measured(i, hw.arm.read_positions(), sample, "calib") for i in range(3)]
    path = tmp_path / "c.mcap"
    with CampaignRecorder(path, {}) as rec:
        for record in records:
            rec.pose(record)
    recording = read_recording(path)
    assert recording.pose_records() == records
    data, split = measurements_from_recording(recording)
    assert data.pose_id == ("p000", "p001", "p002") and split == ("calib",) * 3
    assert data.orientation_deg is not None and data.orientation_deg.shape == (3, 3)


def _good() -> dict[str, Any]:
    return {
        "pose_index": 2,
        "q_deg": [0, 10, 20, -30, 40],
        "encoder": [1, 2, 3, 4, 5],
        "position_mm": [300, -200, 100],
        "orientation_deg": None,
        "samples": 10,
        "std_mm": [0.01, 0.01, 0.01],
    }


@pytest.mark.parametrize(
    ("change", "error"),
    [
        ({"q_deg": [1, 2, 3]}, "q_deg: expected 5 numbers, got [1, 2, 3]"),
        ({"q_deg": [1, 2, 3, 4, "x"]}, "q_deg: expected 5 finite numbers"),
        ({"encoder": [1.5, 2, 3, 4, 5]}, "encoder: expected 5 integers"),
        ({"pose_index": -1}, "pose_index: expected an integer >= 0, got -1"),
        ({"samples": True}, "samples: expected an integer >= 0, got true"),
        ({"orientation_deg": [1, 2]}, "orientation_deg: expected 3 numbers or null"),
        ({"split": "train"}, 'split: expected one of calib, valid, verify, got "train"'),
        ({"pose_id": 7}, "pose_id: expected a string, got 7"),
        ({"position_mm": None}, "position_mm: expected 3 numbers, got nothing"),
    ],
)
def test_a_malformed_pose_is_refused_naming_its_field(change: dict[str, Any], error: str) -> None:
    doc = _good() | change
    with pytest.raises(InputError) as raised:
        PoseRecord.from_json(doc, "where")
    assert str(raised.value).startswith("where: ") and error in str(raised.value)
    with pytest.raises(jsonschema.ValidationError):  # the schema agrees
        conforms(doc, SCHEMA)


def test_a_missing_field_is_named_and_the_recording_with_it(tmp_path: Path) -> None:
    doc = _good()
    del doc["std_mm"]
    path = tmp_path / "c.mcap"
    with CampaignRecorder(path, {}) as rec:
        rec.write("/campaign/poses", doc)
    recording = read_recording(path)
    assert recording.pose_records() == []  # left out, and said so
    assert recording.bad == [f"{path}: /campaign/poses sequence 1: std_mm: missing"]
    assert PoseRecord.from_json(_good()).to_json() == _good()  # optional fields stay absent
