"""Campaign MCAP recordings: schemas, flush per pose, recovery after a crash, offline calibration."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from cli import run_katanad

from katanad.calibration.problem import Measurements
from katanad.campaign.measurements import measurements_from_recording
from katanad.interchange.csv import read_measurements
from katanad.kinematics.model import NOMINAL, parameters_to_mapping
from katanad.payloads import campaign_event
from katanad.recording.pose_record import PoseRecord
from katanad.recording.reader import read_recording
from katanad.recording.writer import TOPICS, CampaignRecorder, schema_text


def pose_record(data: Measurements, i: int) -> PoseRecord:
    return PoseRecord(
        pose_index=i,
        pose_id=data.pose_id[i],
        q_deg=tuple(data.q_deg[i].tolist()),
        encoder=tuple(int(v) for v in data.q_deg[i] * 100),
        position_mm=tuple(data.position_mm[i].tolist()),
        orientation_deg=None,
        samples=20,
        std_mm=(0.01, 0.01, 0.01),
        split="calib",
    )


def record(path: Path, data: Measurements, count: int) -> list[int]:
    """Record ``count`` poses; returns the file size after each pose's flush."""
    sizes = []
    with CampaignRecorder(path, {"plan": {"robot": "katana-test"}}) as rec:
        rec.write(
            "/arm/parameters", {"action": "read", "parameters": parameters_to_mapping(NOMINAL)}
        )
        for i in range(count):
            rec.write(
                "/katana/joints",
                {"q_deg": data.q_deg[i].tolist(), "encoder": [0] * 5, "moving": False},
            )
            rec.pose(pose_record(data, i))
            sizes.append(path.stat().st_size)
        rec.event(campaign_event("done", "acquisition complete"))
    return sizes


def test_every_recorded_message_matches_its_channel_schema(
    tmp_path: Path, simulated: tuple[Measurements, Measurements]
) -> None:
    path = tmp_path / "c.mcap"
    record(path, simulated[0], 5)
    recording = read_recording(path)
    assert recording.truncated == []
    assert recording.metadata["plan"] == {"robot": "katana-test"}
    checked = 0
    for topic, messages in recording.messages.items():
        schema = json.loads(schema_text(TOPICS[topic]))
        for message in messages:
            jsonschema.validate(message, schema)
            checked += 1
    assert checked == 1 + 5 + 5 + 1


def test_schemas_reject_a_malformed_pose() -> None:
    schema = json.loads(schema_text("katanad.CampaignPose"))
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate({"pose_index": 0, "q_deg": [1, 2, 3]}, schema)


def test_a_file_cut_anywhere_keeps_every_pose_flushed_before_the_cut(
    tmp_path: Path, simulated: tuple[Measurements, Measurements]
) -> None:
    path = tmp_path / "full.mcap"
    sizes = record(path, simulated[0], 12)
    blob = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    for end in np.linspace(sizes[0], sizes[-1] + 50, 40).astype(int):
        cut.write_bytes(blob[:end])
        recording = read_recording(cut)
        flushed = sum(size <= end for size in sizes)
        # A pose whose chunk is whole but whose index records were cut is recovered too.
        assert flushed <= len(recording.poses) <= flushed + 1
        assert recording.truncated == [cut]


def test_recording_survives_sigkill(tmp_path: Path) -> None:
    path = tmp_path / "killed.mcap"
    script = textwrap.dedent(
        f"""
        import sys, time
        from pathlib import Path
        from katanad.recording.pose_record import PoseRecord
        from katanad.recording.writer import CampaignRecorder
        rec = CampaignRecorder(Path({str(path)!r}), {{}})
        for i in range(1000):
            rec.pose(PoseRecord(pose_index=i, q_deg=(0, 10, 20, -30, 40), encoder=(0,) * 5,
                                position_mm=(300, -200, 100), orientation_deg=None, samples=1,
                                std_mm=(0, 0, 0)))
            if i == 7:
                print("ready", flush=True)
            time.sleep(0.01)
        """
    )
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None and proc.stdout.readline().strip() == "ready"
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=10)
    recording = read_recording(path)
    assert len(recording.poses) >= 8
    assert [p["pose_index"] for p in recording.poses] == list(range(len(recording.poses)))


def test_calibrate_and_export_read_a_truncated_recording(
    tmp_path: Path, simulated: tuple[Measurements, Measurements]
) -> None:
    path = tmp_path / "campaign.mcap"
    sizes = record(path, simulated[0], 118)
    path.write_bytes(path.read_bytes()[: sizes[99] + 10])  # killed while measuring pose 100
    done = run_katanad("calibrate", str(path), "--holdout", "0", "--json", timeout=60)
    assert done.returncode == 0, done.stderr
    assert "100 complete pose(s) recovered" in done.stderr
    assert json.loads(done.stdout)["calibration"]["poses"] == 100
    csv = tmp_path / "poses.csv"
    exported = run_katanad("export", str(path), "--csv", str(csv), timeout=60)
    assert exported.returncode == 0, exported.stderr
    table = read_measurements(csv)
    np.testing.assert_allclose(table.measurements.q_deg, simulated[0].q_deg[:100], atol=1e-6)
    assert (
        measurements_from_recording(read_recording(path))[0].pose_id == table.measurements.pose_id
    )


def test_a_file_that_is_not_mcap_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "junk.mcap"
    path.write_bytes(b"this is not a recording at all")
    done = run_katanad("calibrate", str(path), timeout=60)
    assert done.returncode == 2
    assert "junk.mcap: not an MCAP recording" in done.stderr
    assert "Traceback" not in done.stderr


@pytest.mark.parametrize("size", [0, 3])
def test_a_segment_cut_before_its_header_is_an_empty_recording(tmp_path: Path, size: int) -> None:
    # SIGKILL between creating a segment and its first flush leaves it empty (or nearly).
    path = tmp_path / "campaign-002.mcap"
    path.write_bytes(b"\x89MCAP0\r\n"[:size])
    recording = read_recording(path)
    assert recording.poses == [] and recording.truncated == [path]


def test_foreign_channels_are_skipped_and_bad_pose_records_named_without_losing_good_ones(
    tmp_path: Path, simulated: tuple[Measurements, Measurements]
) -> None:
    """A file another program also wrote into (a camera's binary channel), with a few broken
    pose records among 30 good ones: every good pose is kept, each bad one is named by file,
    topic and sequence with the field it gets wrong."""
    from mcap.writer import Writer

    data = simulated[0]
    good = [pose_record(data, i).to_json() for i in range(30)]
    bad: list[object] = [
        {**good[0], "pose_index": "abc"},
        {k: v for k, v in good[1].items() if k != "pose_index"},
        [1, 2, 3],
        {**good[2], "q_deg": [720.0, *good[2]["q_deg"][1:]]},
    ]
    path = tmp_path / "mixed.mcap"
    with path.open("wb") as handle:
        writer = Writer(handle)
        writer.start()
        schema = writer.register_schema(
            "katanad.CampaignPose", "jsonschema", schema_text("katanad.CampaignPose").encode()
        )
        poses = writer.register_channel("/campaign/poses", "json", schema)
        camera = writer.register_channel("/camera/image", "cdr", 0)
        sequence = 0
        for i, message in enumerate(good):
            sequence += 1
            writer.add_message(poses, i, json.dumps(message).encode(), i, sequence)
            writer.add_message(camera, i, b"\x00\xff\x10 not json", i, i)
            if i % 7 == 3 and bad:  # a broken record every few poses
                sequence += 1
                writer.add_message(poses, i, json.dumps(bad.pop(0)).encode(), i, sequence)
        sequence += 1
        writer.add_message(poses, 99, b"{not json", 99, sequence)
        writer.finish()
    recording = read_recording(path)
    assert recording.truncated == []
    assert recording.foreign == {"/camera/image": 30}
    assert [r.pose_index for r in recording.pose_records()] == list(range(30))
    assert len(recording.bad) == 5
    assert all(line.startswith(f"{path}: /campaign/poses sequence ") for line in recording.bad)
    reasons = "\n".join(recording.bad)
    for why in (
        'pose_index: expected an integer >= 0, got "abc"',
        "pose_index: missing",
        "expected a JSON object, got [1, 2, 3]",
        "q_deg: joint 1 at 720 deg is outside its limits [-173.35, 165.65]",
        "not a JSON message",
    ):
        assert why in reasons
    done = run_katanad("calibrate", str(path), "--holdout", "0", "--json", timeout=60)
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["calibration"]["poses"] == 30
    assert done.stderr.count("; left out") == 5 and "Traceback" not in done.stderr
    assert "cut short" not in done.stderr
