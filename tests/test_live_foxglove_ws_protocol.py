"""The live view (issue 26) held against Foxglove's own implementation of the protocol:
@foxglove/ws-protocol's ``FoxgloveClient`` (what Foxglove Studio's WebSocket player is built on),
over the ``ws`` package, in node (tests/foxglove_ws/watch.mjs; ``make test`` installs both with
``npm ci`` from tests/foxglove_ws's lock file). ``katanad run-campaign --live`` runs against the
in-process emulator while the library's client watches it and prints what it decoded, one JSON
line per event; tests/test_live_view.py does the same with the protocol client written here."""

from __future__ import annotations

import hashlib
import json
import re
import shutil
import struct
import subprocess
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
import yaml
from campaign_plans import small_plan
from cli import run_katanad
from foxglove_client import assert_advertised
from netutil import free_port

from katanad.interchange.urdf import JOINT_NAMES, LINK_NAMES, TARGET_LINK
from katanad.kinematics.katana_description import MESH_URIS
from katanad.recording.reader import read_recording
from katanad.recording.writer import TOPICS

ROOT = Path(__file__).resolve().parents[1]
WATCH = Path(__file__).resolve().parent / "foxglove_ws"
#: What @foxglove/ws-protocol 0.8.0's client offers (``FoxgloveClient.SUPPORTED_SUBPROTOCOL``):
#: the protocol's older name only. foxglove-sdk 0.30.3 accepts only ``foxglove.sdk.v1``, so the
#: library's client gets in only through katanad's gate, which renames it on the way through.
LIBRARY_SUBPROTOCOL = "foxglove.websocket.v1"


@pytest.fixture(scope="module")
def watch() -> list[str]:
    """``node tests/foxglove_ws/watch.mjs``, with the library `make test` installs."""
    node = shutil.which("node")
    assert node is not None, "node is installed"
    installed = WATCH / "node_modules" / "@foxglove" / "ws-protocol"
    assert installed.is_dir(), "@foxglove/ws-protocol installed: `make test` runs npm ci"
    return [node, str(WATCH / "watch.mjs")]


@dataclass
class Watched:
    """What the library's client printed, and the campaign's own output."""

    events: list[dict[str, Any]]
    stdout: str

    def of(self, kind: str) -> list[dict[str, Any]]:
        return [e for e in self.events if e["event"] == kind]

    def topic(self, name: str) -> list[dict[str, Any]]:
        return [e["payload"] for e in self.of("message") if e["topic"] == name]


def write_plan(tmp_path: Path) -> Path:
    plan = tmp_path / "plan.yaml"
    plan.write_text(yaml.safe_dump(small_plan().document()), encoding="utf-8")
    return plan


def watch_campaign(
    watch: list[str], tmp_path: Path, *live_args: str, fetch: tuple[str, ...] = ()
) -> Watched:
    """``katanad run-campaign --live`` with the library's client watching from the moment the
    view listens: started first, it retries until it connects, then asks for the URDF parameter
    at once and again after each ``/arm/parameters`` message, subscribes to its updates, and
    fetches ``fetch``."""
    port = free_port()
    client = subprocess.Popen(
        [
            *watch,
            "--port",
            str(port),
            "--wait-s",
            "30",
            "--timeout-s",
            "60",
            "--get-parameter",
            "/robot_description",
            "--ask-on",
            "/arm/parameters",
            "--subscribe-parameter",
            "/robot_description",
            *(f"--fetch={uri}" for uri in fetch),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        out = tmp_path / "campaign"
        plan = write_plan(tmp_path)
        done = run_katanad(
            "run-campaign", str(plan), "--out", str(out), "--live", f"127.0.0.1:{port}", *live_args
        )
        printed, errors = client.communicate(timeout=30)
    finally:
        if client.poll() is None:
            client.kill()
            client.communicate()
    assert done.returncode == 0, done.stdout + done.stderr
    assert f"live view: ws://127.0.0.1:{port}" in done.stdout
    assert client.returncode == 0, printed + errors
    events = [json.loads(line) for line in printed.splitlines()]
    assert events and events[-1]["event"] == "close", events[-3:]  # the server ended it
    return Watched(events, done.stdout)


def readme_channels() -> dict[str, str]:
    """The live view's topics -> schema names, as README's table lists them."""
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    section = readme.split("## Live view (Foxglove, Lichtblick)", 1)[1].split("\n## ", 1)[0]
    channels: dict[str, str] = {}
    for row in re.findall(r"(?m)^\| `/.*$", section):
        topics_cell, schema_cell = (cell.strip() for cell in row.strip("|").split("|")[:2])
        for topic in re.findall(r"`(/[^`]+)`", topics_cell):
            named = re.fullmatch(r"`([\w.]+)`", schema_cell)
            channels[topic] = named.group(1) if named else TOPICS[topic]  # "as recorded"
    return channels


def urdf_meshes(urdf: str) -> list[str | None]:
    return [mesh.get("filename") for mesh in ET.fromstring(urdf).iter("mesh")]


def test_foxgloves_own_client_connects_through_the_gate_and_sees_the_whole_campaign(
    watch: list[str], tmp_path: Path
) -> None:
    got = watch_campaign(watch, tmp_path)
    recording = read_recording(*sorted((tmp_path / "campaign").glob("campaign-*.mcap")))
    measured = len(recording.poses)
    assert measured == 40

    # The library offered only the old name and the gate answered with it (ws refuses a reply
    # that names a subprotocol it did not offer); behind the gate, foxglove-sdk's server.
    (opened,) = got.of("open")
    assert (opened["offered"], opened["protocol"]) == ([LIBRARY_SUBPROTOCOL], LIBRARY_SUBPROTOCOL)
    (info,) = got.of("serverInfo")
    assert info["name"] == "katanad katana-test"
    assert info["metadata"]["fg-library"].startswith("foxglove-sdk-python/")
    assert "parameters" in info["capabilities"]
    assert "assets" not in info["capabilities"]  # no --live-assets: no meshes to fetch
    kinds = [e["event"] for e in got.events]
    assert kinds[:3] == ["open", "serverInfo", "advertise"]
    assert not {"error", "status", "unadvertise"} & set(kinds)

    # Every channel README lists, and only those, with its schema from protocols/schemas,
    # JSON-encoded; every message the library decoded as JSON.
    advertised = {c["topic"]: c for c in got.of("advertise")}
    channels = readme_channels()
    assert set(advertised) == set(channels)
    assert_advertised(advertised, channels)

    # Connected before the campaign ended, so the library saw poses measured live.
    assert len(got.topic("/katana/joints")) > 0 and len(got.topic("/campaign/poses")) > 0
    progress = got.topic("/campaign/progress")
    assert progress[0]["pose"] < measured
    assert (progress[-1]["phase"], progress[-1]["pose"], progress[-1]["poses"]) == ("done", 40, 40)
    assert got.topic("/campaign/events")[-1]["kind"] == "finished"

    # /tf: base -> katana_base_link -> the five links -> the target, as the URDF chains them,
    # and the tracker's and the tool's frames; /joint_states at the arm's last joint state.
    final = got.topic("/tf")[-1]["transforms"]
    chain = [t for t in final if t["child_frame_id"] not in ("tracker", "tool")]
    assert [t["child_frame_id"] for t in chain] == ["katana_base_link", *LINK_NAMES, TARGET_LINK]
    assert [t["parent_frame_id"] for t in chain] == ["base", "katana_base_link", *LINK_NAMES]
    assert {t["child_frame_id"] for t in final} >= {"tracker", "tool"}
    last_q = [
        m["q_deg"]
        for m in (*recording.topic("/katana/joints"), *recording.topic("/campaign/verification"))
    ][-1]
    joints = got.topic("/joint_states")[-1]
    assert joints["name"] == list(JOINT_NAMES) and joints["q_deg"] == last_q

    # /campaign/residuals: a marker added per pose as it is measured (each update one entity,
    # a pose not shown before; the first the client gets may be the whole scene so far, which
    # a subscriber is sent), then after the fit one scene of every pose against the calibrated
    # model, as recorded.
    scenes = got.topic("/campaign/residuals")
    *during, last = scenes

    def models(scene: dict[str, Any]) -> set[str]:
        return {m["value"] for e in scene["entities"] for m in e["metadata"] if m["key"] == "model"}

    assert all(models(s) == {"before"} for s in during)
    added = [s["entities"][0]["id"] for s in during[1:]]
    assert all(len(s["entities"]) == 1 for s in during[1:])
    assert added == sorted(set(added), key=lambda i: int(i.removeprefix("pose-")))
    poses = [f"pose-{p.pose_index}" for p in recording.pose_records()]
    assert {e["id"] for s in during for e in s["entities"]} == set(poses)
    assert models(last) == {"after"} and sorted(e["id"] for e in last["entities"]) == sorted(poses)
    assert last == recording.topic("/campaign/residuals")[-1]

    # /robot_description, the server parameter the 3D panel reads: answered at once and after
    # each model read or written (the replies carry the request's id), and pushed to the
    # client, which subscribed to its updates (foxglove-sdk advertises parametersSubscribe),
    # when the model changes (no id); each time the URDF the topic carries then. The last, the
    # calibrated model's URDF as recorded, naming katana_description's meshes.
    answers = [a for a in got.of("parameterValues") if "id" in a]
    updates = [u for u in got.of("parameterValues") if "id" not in u]
    assert "parametersSubscribe" in info["capabilities"]
    assert len(answers) >= 2 and [a["id"] for a in answers] == [
        f"ask-{n}" for n in range(1, len(answers) + 1)
    ]
    assert len(updates) >= 1

    def urdf_of(reply: dict[str, Any]) -> str:
        ((name, value),) = [(p["name"], p["value"]) for p in reply["parameters"]]
        assert name == "/robot_description"
        return str(value)

    described = [d["data"] for d in got.topic("/robot_description")]
    written = recording.topic("/robot_description")[-1]["data"]
    assert urdf_of(answers[-1]) == urdf_of(updates[-1]) == described[-1] == written
    assert recording.topic("/arm/parameters")[-1]["action"] == "write"
    assert {urdf_of(r) for r in (*answers, *updates)} <= set(described)
    assert urdf_meshes(written) == list(MESH_URIS)


def stl(name: str) -> bytes:
    """A binary STL of one triangle, its header naming ``name``: bytes of the test's own, not
    all of them text."""
    header = f"katanad test mesh {name}".encode()[:80].ljust(80, b"\0")
    triangle = struct.pack("<12fH", 0, 0, 1, 0, 0, 0, 0.01, 0, 0, 0, 0.01, 0, 0)
    return header + struct.pack("<I", 1) + triangle


def test_foxgloves_own_client_fetches_served_meshes_byte_for_byte_and_is_refused_others(
    watch: list[str], tmp_path: Path
) -> None:
    share = tmp_path / "share"
    meshes = {uri: stl(uri) for uri in MESH_URIS[:-1]}  # the last one missing
    for uri, data in meshes.items():
        path = share / uri.removeprefix("package://")
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(data)
    missing = MESH_URIS[-1]
    made_up = "package://katana_description/../../../etc/passwd"
    asked = (MESH_URIS[0], MESH_URIS[1], missing, made_up)
    got = watch_campaign(watch, tmp_path, "--live-assets", str(share), fetch=asked)
    assert f"17 of 18 meshes found under {share}; missing: {missing}" in got.stdout

    (info,) = got.of("serverInfo")
    assert "assets" in info["capabilities"]
    # The meshes the library would fetch are those the URDF it is given names.
    (first, *_) = got.of("parameterValues")
    assert urdf_meshes(first["parameters"][0]["value"]) == list(MESH_URIS)

    replies = {r["uri"]: r for r in got.of("fetchAssetResponse")}
    assert set(replies) == set(asked)
    assert [replies[uri]["requestId"] for uri in asked] == [1, 2, 3, 4]
    for uri in asked[:2]:
        data = meshes[uri]
        assert replies[uri]["status"] == "success"
        assert replies[uri]["byteLength"] == len(data) == 134
        assert replies[uri]["sha256"] == hashlib.sha256(data).hexdigest()
    for uri in (missing, made_up):
        assert replies[uri]["status"] == "error" and replies[uri]["error"], replies[uri]
    assert not got.of("error")
