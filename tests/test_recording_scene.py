"""Issue 26: a campaign's recording carries what the live view shows, the URDF
(``/robot_description``) and the residual markers (``/campaign/residuals``,
``/campaign/residual_mm``), so replaying its MCAP looks like watching it live. One small campaign
against the in-process emulator, stopped at pose 15 and resumed, read with the mcap library's own
reader."""

from __future__ import annotations

import itertools
import json
import threading
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import jsonschema
import numpy as np
import pytest
import yaml
from campaign_plans import small_plan
from foxglove_client import matrix
from mcap.reader import make_reader

from katanad.campaign.hardware import connect
from katanad.campaign.runner import Campaign
from katanad.cli import main
from katanad.interchange.params import read_model_file
from katanad.interchange.urdf import LINK_NAMES, TARGET_LINK
from katanad.kinematics.forward import forward_kinematics
from katanad.kinematics.model import parameters_from_mapping
from katanad.recording.pose_record import PoseRecord
from katanad.recording.reader import read_recording
from katanad.recording.scene import CampaignScene
from katanad.recording.writer import CampaignRecorder, schema_text

SHOWN = {
    "/robot_description": "katanad.RobotDescription",
    "/campaign/residuals": "foxglove.SceneUpdate",
    "/campaign/residual_mm": "katanad.Residuals",
    "/arm/frames": "foxglove.FrameTransforms",
}
STOP_AT = 15


@dataclass
class Segment:
    """One MCAP file: its channels by topic (schema name, schema encoding, message encoding,
    schema text) and its messages (topic, decoded) in file order."""

    channels: dict[str, tuple[str, str, str, str]]
    messages: list[tuple[str, Any]]

    def topic(self, name: str) -> list[Any]:
        return [m for t, m in self.messages if t == name]


def read_segment(path: Path) -> Segment:
    with path.open("rb") as stream:
        reader = make_reader(stream, validate_crcs=True)
        summary = reader.get_summary()
        assert summary is not None  # finished: the footer and summary are there
        channels = {
            c.topic: (
                summary.schemas[c.schema_id].name,
                summary.schemas[c.schema_id].encoding,
                c.message_encoding,
                summary.schemas[c.schema_id].data.decode(),
            )
            for c in summary.channels.values()
        }
        messages = [
            (channel.topic, json.loads(message.data))
            for _, channel, message in reader.iter_messages(log_time_order=False)
        ]
    return Segment(channels, messages)


@pytest.fixture(scope="module")
def campaign(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The small plan (with write-back), stopped after pose 15 and resumed."""
    directory = tmp_path_factory.mktemp("scene") / "campaign"
    stop = threading.Event()

    def stop_at(progress: dict[str, Any]) -> None:
        if progress["phase"] == "acquiring" and progress["pose"] == STOP_AT:
            stop.set()

    plan = small_plan(verification={"enabled": False})  # not what is shown
    with connect(plan) as hw:  # one emulator for both runs, as the service has one arm
        first = Campaign(plan, directory, stop=stop, progress=stop_at, echo=lambda _: None)
        assert first.run(hw).status == "interrupted"
        second = Campaign.resume(directory, echo=lambda _: None).run(hw)
    assert second.status == "done", second.message
    return directory


@pytest.fixture(scope="module")
def segments(campaign: Path) -> list[Segment]:
    paths = sorted(campaign.glob("campaign-*.mcap"))
    assert [p.name for p in paths] == ["campaign-001.mcap", "campaign-002.mcap"]
    return [read_segment(p) for p in paths]


def urdf_body(text: str) -> bytes:
    """The URDF without its header comment (which names where the model came from)."""
    return ET.tostring(ET.fromstring(text))


def katanad_urdf(params: Path, out: Path) -> str:
    assert main(["urdf", str(params), "--out", str(out)]) == 0
    return out.read_text(encoding="utf-8")


def parameter_file(message: dict[str, Any], path: Path) -> Path:
    """The model of an ``/arm/parameters`` message as a parameter file, every digit (a campaign's
    params-before.yaml rounds to 1e-9): exactly as the arm holds it."""
    doc = {"format": "katanad-parameters/3", "parameters": message["parameters"]}
    path.write_text(yaml.safe_dump(doc), encoding="utf-8")
    return path


def model_of(entity: dict[str, Any], key: str) -> str:
    (value,) = [m["value"] for m in entity["metadata"] if m["key"] == key]
    return str(value)


def test_the_recording_carries_the_urdf_and_one_residual_marker_per_measured_pose(
    campaign: Path, segments: list[Segment], tmp_path: Path
) -> None:
    for segment in segments:  # the live view's topics, schemas and encodings
        for topic, schema in SHOWN.items():
            name, schema_encoding, encoding, text = segment.channels[topic]
            assert (name, schema_encoding, encoding) == (schema, "jsonschema", "json")
            assert json.loads(text) == json.loads(schema_text(schema))
            validator = jsonschema.Draft202012Validator(json.loads(text))
            for message in segment.topic(topic):
                validator.validate(message)
    messages = [m for s in segments for m in s.messages]
    poses = {m["pose_index"]: m for t, m in messages if t == "/campaign/poses"}
    assert sorted(poses) == list(range(40))

    # Each pose's marker is recorded just before the pose, so the flush that keeps the pose keeps
    # it: one entity, the pose's, against the model the arm held.
    at = [i for i, (topic, _) in enumerate(messages) if topic == "/campaign/poses"]
    assert {(messages[i - 2][0], messages[i - 1][0]) for i in at} == {
        ("/campaign/residuals", "/campaign/residual_mm")
    }
    before = [(messages[i - 2][1], messages[i - 1][1]) for i in at]
    held = read_model_file(campaign / "params-before.yaml")[0]
    for (scene, numbers), (index, pose) in zip(before, sorted(poses.items()), strict=True):
        (entity,) = scene["entities"]
        assert entity["id"] == f"pose-{index}" and model_of(entity, "model") == "before"
        assert len(entity["spheres"]) == 1 and len(entity["arrows"]) == 1
        assert entity["texts"][0]["text"].endswith(" mm")
        residual = np.linalg.norm(
            forward_kinematics(np.array([pose["q_deg"]]), held).position[0] - pose["position_mm"]
        )
        assert float(model_of(entity, "residual_mm")) == pytest.approx(residual, abs=1e-4)
        assert numbers["model"] == "before" and numbers["pose_index"] == list(range(index + 1))
        assert numbers["residual_mm"][numbers["pose_index"].index(index)] == pytest.approx(
            residual, abs=1e-9
        )

    # After the fit, every measured pose's marker against the calibrated model, in one scene
    # that replaces the ones before; the residuals shrink.
    result = segments[1].topic("/calibration/result")[-1]
    scenes = segments[1].topic("/campaign/residuals")
    (fitted,) = [s for s in scenes if model_of(s["entities"][0], "model") == "after"]
    assert fitted == scenes[-1]
    assert [d["type"] for d in fitted["deletions"]] == [1]  # every earlier marker
    assert [e["id"] for e in fitted["entities"]] == [f"pose-{i}" for i in range(40)]
    calibrated = parameters_from_mapping(result["parameters"])
    q = np.array([poses[i]["q_deg"] for i in range(40)])
    measured = np.array([poses[i]["position_mm"] for i in range(40)])
    after = np.linalg.norm(forward_kinematics(q, calibrated).position - measured, axis=1)
    numbers = segments[1].topic("/campaign/residual_mm")[-1]
    assert numbers["model"] == "after" and numbers["pose_index"] == list(range(40))
    np.testing.assert_allclose(numbers["residual_mm"], after, atol=1e-9)
    drawn = [float(model_of(scene["entities"][0], "residual_mm")) for scene, _ in before]
    assert np.mean(after) < np.mean(drawn) / 5

    # /robot_description: first the URDF `katanad urdf` writes of the model the arm held, last
    # that of the calibrated model as written to the arm.
    descriptions = [m for s in segments for m in s.topic("/robot_description")]
    read, *_ = segments[0].topic("/arm/parameters")
    np.testing.assert_allclose(parameters_from_mapping(read["parameters"]), held, atol=1e-9)
    first = katanad_urdf(parameter_file(read, tmp_path / "read.yaml"), tmp_path / "read.urdf")
    assert urdf_body(descriptions[0]["data"]) == urdf_body(first)
    (written,) = [m for m in segments[1].topic("/arm/parameters") if m["action"] == "write"]
    np.testing.assert_allclose(
        parameters_from_mapping(written["parameters"]), calibrated, atol=1e-4
    )  # REAL32 in the arm
    last = katanad_urdf(parameter_file(written, tmp_path / "written.yaml"), tmp_path / "w.urdf")
    assert urdf_body(descriptions[-1]["data"]) == urdf_body(last)
    assert urdf_body(descriptions[-1]["data"]) != urdf_body(first)
    # Each URDF just before the /arm/parameters it shows (a listener finds it already there).
    shown = [i for i, (t, _) in enumerate(messages) if t == "/robot_description"]
    shows = [next(t for t, _ in messages[i:] if t not in SHOWN) for i in shown]
    assert shows == ["/arm/parameters"] * len(shown)


def test_the_recording_poses_the_urdf_where_the_arm_stood_at_every_recorded_joint_state(
    segments: list[Segment],
) -> None:
    held = None
    checked = 0
    for segment in segments:
        messages = segment.messages
        for i, (topic, message) in enumerate(messages):
            if topic == "/arm/parameters":
                held = parameters_from_mapping(message["parameters"])
            if topic != "/katana/joints":
                continue
            frames_topic, frames = messages[i - 1]  # recorded just before the joints they show
            assert frames_topic == "/arm/frames" and held is not None
            chain = [t for t in frames["transforms"]]
            assert [t["child_frame_id"] for t in chain] == [
                "katana_base_link",
                *LINK_NAMES,
                TARGET_LINK,
            ]
            composed = np.eye(4)
            for transform in chain:
                composed = composed @ matrix(transform)
            q = np.array([message["q_deg"]])
            np.testing.assert_allclose(
                composed[:3, 3], forward_kinematics(q, held).position[0], atol=1e-6
            )
            checked += 1
    assert checked == 40  # every measured pose


def test_a_resumed_segment_replays_on_its_own_and_the_reader_counts_the_scene_as_katanads(
    campaign: Path, segments: list[Segment], capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    cut, resumed = segments
    assert [s["entities"][0]["id"] for s in cut.topic("/campaign/residuals")] == [
        f"pose-{i}" for i in range(STOP_AT)
    ]
    # The resumed run's first read shows the earlier segment's poses at once, against the model
    # it read, instead of whatever was drawn before; then its own poses, one by one.
    opening, *rest = resumed.topic("/campaign/residuals")
    assert [d["type"] for d in opening["deletions"]] == [1]
    assert [e["id"] for e in opening["entities"]] == [f"pose-{i}" for i in range(STOP_AT)]
    assert {model_of(e, "model") for e in opening["entities"]} == {"before"}
    assert [s["entities"][0]["id"] for s in rest[:-1]] == [f"pose-{i}" for i in range(STOP_AT, 40)]
    assert all(not s["deletions"] and len(s["entities"]) == 1 for s in rest[:-1])
    assert resumed.topic("/campaign/residual_mm")[0]["pose_index"] == list(range(STOP_AT))
    assert resumed.messages[0][0] == "/robot_description"  # before a single marker

    # katanad's own channels: decoded, never counted as another program's; export still works.
    recording = read_recording(*sorted(campaign.glob("campaign-*.mcap")))
    assert recording.foreign == {} and recording.bad == [] and recording.truncated == []
    assert len(recording.topic("/campaign/residuals")) == sum(
        len(s.topic("/campaign/residuals")) for s in segments
    )
    csv = tmp_path / "poses.csv"
    assert main(["export", str(campaign), "--csv", str(csv)]) == 0
    out, err = capsys.readouterr()
    assert "40 poses written" in out and "skipped" not in err


def test_a_recording_cut_anywhere_keeps_the_marker_of_every_pose_it_keeps(tmp_path: Path) -> None:
    path = tmp_path / "c.mcap"
    sizes = []
    with CampaignRecorder(path, {}, scene=CampaignScene()) as rec:
        rec.write("/arm/parameters", {"action": "read", "parameters": {}})
        for i in range(6):
            rec.pose(
                PoseRecord(
                    pose_index=i, q_deg=(10.0 * i, 10, 20, -30, 40), encoder=(0,) * 5,
                    position_mm=(300, -200, 100), orientation_deg=None, samples=1,
                    std_mm=(0, 0, 0),
                )
            )  # fmt: skip
            sizes.append(path.stat().st_size)
    blob = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    middles = [(a + b) // 2 for a, b in itertools.pairwise(sizes)]
    for end in sorted({*middles, *sizes, *(size - 1 for size in sizes), len(blob)}):
        cut.write_bytes(blob[:end])
        recording = read_recording(cut)
        kept = {f"pose-{p.pose_index}" for p in recording.pose_records()}
        drawn = {e["id"] for s in recording.topic("/campaign/residuals") for e in s["entities"]}
        assert kept <= drawn and len(kept) >= sum(size <= end for size in sizes)


def test_a_message_the_scene_cannot_show_is_recorded_all_the_same(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    path = tmp_path / "c.mcap"
    with CampaignRecorder(path, {}, scene=CampaignScene()) as rec:
        for _ in range(2):
            rec.write("/arm/parameters", {"action": "read", "parameters": {"a2": "wide"}})
    recording = read_recording(path)
    assert len(recording.topic("/arm/parameters")) == 2
    assert recording.topic("/robot_description") == []
    assert len([r for r in caplog.records if "shown to no viewer" in r.getMessage()]) == 1
