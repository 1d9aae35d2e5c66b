"""The live view (issue 26): ``katanad run-campaign --live`` against the in-process emulator, with
a Foxglove WebSocket client written here from the protocol (JSON ``serverInfo``, ``advertise``,
``subscribe``, ``getParameters``; binary message data: opcode 0x01, u32 subscription id, u64
timestamp, payload)."""

from __future__ import annotations

import json
import socket
import struct
import subprocess
import sys
import threading
import time
import xml.etree.ElementTree as ET
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from campaign_plans import TRUTH, small_plan
from cli import run_katanad
from foxglove_client import assert_advertised, follow, handshake, matrix, open_client
from netutil import free_port
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import ClientConnection, connect

from katanad.interchange.urdf import LINK_NAMES, TARGET_LINK
from katanad.kinematics.forward import forward_kinematics
from katanad.kinematics.model import parameters_from_mapping
from katanad.recording.reader import read_recording

ROOT = Path(__file__).resolve().parents[1]
LIVE = {
    "/tf": "foxglove.FrameTransforms",
    "/joint_states": "katanad.JointStates",
    "/campaign/progress": "katanad.CampaignProgress",
    "/campaign/events": "katanad.CampaignEvent",
    "/campaign/residuals": "foxglove.SceneUpdate",
    "/robot_description": "katanad.RobotDescription",
    "/campaign/poses": "katanad.CampaignPose",
    "/arm/parameters": "katanad.ArmParameters",
    "/calibration/result": "katanad.CalibrationResult",
}


def write_plan(tmp_path: Path, **sections: dict[str, Any]) -> Path:
    plan = tmp_path / "plan.yaml"
    plan.write_text(yaml.safe_dump(small_plan(**sections).document()), encoding="utf-8")
    return plan


@contextmanager
def campaign(plan: Path, out: Path, port: int) -> Iterator[subprocess.Popen[str]]:
    cmd = [sys.executable, "-m", "katanad", "run-campaign", str(plan), "--out", str(out)]
    proc = subprocess.Popen(
        [*cmd, "--live", f"127.0.0.1:{port}"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        yield proc
    finally:
        try:
            proc.wait(timeout=180)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def urdf_body(text: str) -> bytes:
    """The URDF without its header comment (which names where the model came from)."""
    return ET.tostring(ET.fromstring(text))


def test_a_client_sees_the_campaign_channels_frames_residuals_and_urdf(tmp_path: Path) -> None:
    port = free_port()
    out = tmp_path / "campaign"
    asked_after_write: list[bool] = []

    def on_message(ws: ClientConnection, topic: str, payload: dict[str, Any]) -> None:
        if topic == "/arm/parameters" and payload["action"] == "write" and not asked_after_write:
            asked_after_write.append(True)
            ws.send(
                json.dumps(
                    {
                        "op": "getParameters",
                        "parameterNames": ["/robot_description"],
                        "id": "written",
                    }
                )
            )

    with campaign(write_plan(tmp_path), out, port) as proc:
        got = follow(port, on_message)
    stdout, stderr = proc.communicate()
    assert proc.returncode == 0, stdout + stderr
    assert f"live view: ws://127.0.0.1:{port}" in stdout

    # The advertised channels, each with its schema from protocols/schemas, JSON-encoded.
    assert_advertised({c["topic"]: c for c in got.channels.values()}, LIVE)

    recording = read_recording(*sorted(out.glob("campaign-*.mcap")))
    measured = len(recording.poses)
    assert measured == 40

    # /tf: the five link frames and the target, chained as the URDF has them; composed, they put
    # the target where katanad's FK puts the tool, for the arm's last joint state and model.
    final = got.topic("/tf")[-1]["transforms"]
    chain = [
        t
        for t in final
        if t["parent_frame_id"] != "base" or t["child_frame_id"] == "katana_base_link"
    ]
    children = [t["child_frame_id"] for t in chain]
    assert children == ["katana_base_link", *LINK_NAMES, TARGET_LINK]
    assert [t["parent_frame_id"] for t in chain] == ["base", "katana_base_link", *LINK_NAMES]
    composed = np.eye(4)
    for transform in chain:
        composed = composed @ matrix(transform)
    last_q = [
        m["q_deg"]
        for m in (*recording.topic("/katana/joints"), *recording.topic("/campaign/verification"))
    ][-1]
    assert got.topic("/joint_states")[-1]["q_deg"] == last_q
    held = parameters_from_mapping(recording.topic("/arm/parameters")[-1]["parameters"])
    tool = forward_kinematics(np.array([last_q]), held).position[0]
    assert np.abs(composed[:3, 3] - tool).max() < 1e-6
    assert {t["child_frame_id"] for t in final} >= {"tracker", "tool"}

    # /campaign/residuals: one marker (entity) per measured pose, after the fit the calibrated
    # model's; labelled in mm.
    scenes = got.topic("/campaign/residuals")
    last = scenes[-1]["entities"]
    assert len(last) == measured
    assert sorted(e["id"] for e in last) == sorted(
        f"pose-{p.pose_index}" for p in recording.pose_records()
    )
    assert all(len(e["spheres"]) == 1 and len(e["arrows"]) == 1 for e in last)
    assert all(e["texts"][0]["text"].endswith(" mm") for e in last)
    assert {m["value"] for e in last for m in e["metadata"] if m["key"] == "model"} == {"after"}
    assert any(m["value"] == "before" for s in scenes for e in s["entities"] for m in e["metadata"])
    before = [
        float(m["value"])
        for s in scenes[:-1]
        for e in s["entities"][-1:]
        for m in e["metadata"]
        if m["key"] == "residual_mm"
    ]
    after = [float(m["value"]) for e in last for m in e["metadata"] if m["key"] == "residual_mm"]
    assert np.mean(after) < np.mean(before) / 5

    # /robot_description, asked for once the calibrated model is written: `katanad urdf`'s URDF
    # of that model; the latched topic carries the same text.
    written = recording.topic("/arm/parameters")[-1]
    assert written["action"] == "write"
    params_file = tmp_path / "written.yaml"
    # Every digit (write_parameters rounds to 1e-9): the model exactly as the arm holds it.
    doc = {"format": "katanad-parameters/3", "parameters": written["parameters"]}
    params_file.write_text(yaml.safe_dump(doc), encoding="utf-8")
    urdf_file = tmp_path / "written.urdf"
    done = run_katanad("urdf", str(params_file), "--out", str(urdf_file))
    assert done.returncode == 0, done.stderr
    reply = next(p for p in got.parameters if p.get("id") == "written")
    (value,) = [p["value"] for p in reply["parameters"] if p["name"] == "/robot_description"]
    assert urdf_body(value) == urdf_body(urdf_file.read_text(encoding="utf-8"))
    assert got.topic("/robot_description")[-1]["data"] == value
    # What the client was shown is what the recording holds: replayed, the campaign looks alike.
    assert recording.topic("/robot_description")[-1] == got.topic("/robot_description")[-1]
    assert recording.topic("/campaign/residuals")[-1] == scenes[-1]
    assert recording.topic("/campaign/residual_mm")[-1] == got.topic("/campaign/residual_mm")[-1]
    assert got.topic("/campaign/events")[-1]["kind"] == "finished"


def _figures(directory: Path) -> dict[str, Any]:
    """result.json but for the campaign's own id and times."""
    result: dict[str, Any] = json.loads((directory / "result.json").read_text(encoding="utf-8"))
    result.pop("campaign")
    return result


def _noiseless_plan(tmp_path: Path) -> Path:
    """The small plan with a noiseless tracker: which frames a pose samples depends on timing,
    so only without noise are two runs' figures equal to the last digit. 80 poses: long enough
    for 50 visits even on a loaded machine (with 40, a run whose tests took twice their usual
    time ended after 47)."""
    truth = yaml.safe_load(Path(TRUTH).read_text(encoding="utf-8"))
    truth["tracker"] = {"noise_mm": 0.0}
    path = tmp_path / "truth.yaml"
    path.write_text(yaml.safe_dump(truth), encoding="utf-8")
    return write_plan(tmp_path, bus={"truth": str(path)}, poses={"count": 80})


def _silent_client(port: int) -> socket.socket:
    """A WebSocket client that completes the upgrade, subscribes to everything, then never reads."""
    deadline = time.monotonic() + 30
    while True:
        try:
            sock = socket.create_connection(("127.0.0.1", port), timeout=5)
            break
        except OSError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.05)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    sock.sendall(
        b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
        b"Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n"
        b"Sec-WebSocket-Protocol: foxglove.sdk.v1\r\n\r\n"
    )
    head = b""
    while b"\r\n\r\n" not in head:
        head += sock.recv(1)
    assert head.startswith(b"HTTP/1.1 101"), head
    body = json.dumps(
        {"op": "subscribe", "subscriptions": [{"id": i, "channelId": i} for i in range(1, 20)]}
    ).encode()
    mask = b"\x01\x02\x03\x04"
    masked = bytes(b ^ mask[i % 4] for i, b in enumerate(body))
    sock.sendall(bytes([0x81, 0x80 | 126]) + struct.pack(">H", len(body)) + mask + masked)
    return sock


def test_clients_that_come_and_go_or_never_read_change_nothing(tmp_path: Path) -> None:
    plan = _noiseless_plan(tmp_path)
    alone = tmp_path / "alone"
    started = time.monotonic()
    done = run_katanad("run-campaign", str(plan), "--out", str(alone), timeout=180)
    alone_s = time.monotonic() - started
    assert done.returncode == 0, done.stderr

    port = free_port()
    out = tmp_path / "watched"
    visits: list[bool] = []  # per visit: whether the campaign was still running after it

    def come_and_go(proc: subprocess.Popen[str]) -> None:
        while proc.poll() is None and len(visits) < 50:
            try:
                with open_client(port, "foxglove.websocket.v1", wait_s=5) as ws:
                    handshake(ws)
                    ws.recv(timeout=2)
                    if len(visits) % 2:  # vanishes: no close frame, the socket just goes
                        ws.socket.shutdown(socket.SHUT_RDWR)
                visits.append(proc.poll() is None)
            except (OSError, InvalidStatus, ConnectionClosed, TimeoutError):
                if proc.poll() is not None:
                    return

    started = time.monotonic()
    with campaign(plan, out, port) as proc:
        silent = _silent_client(port)  # subscribed to everything, never reads
        visitor = threading.Thread(target=come_and_go, args=(proc,))
        visitor.start()
        stdout, stderr = proc.communicate(timeout=180)
        watched_s = time.monotonic() - started
        visitor.join(timeout=30)
        silent.close()
    assert proc.returncode == 0, stdout + stderr
    assert "campaign watched: done, 80/80 poses" in stdout
    assert len(visits) == 50 and all(visits), (len(visits), alone_s, watched_s)
    assert _figures(out) == _figures(alone)
    print(f"campaign alone {alone_s:.1f} s, with 50 visits and a silent client {watched_s:.1f} s")


def test_the_live_server_admits_max_clients_and_both_protocol_names() -> None:
    from katanad.live.server import LiveServer

    server = LiveServer("127.0.0.1", 0, max_clients=2)
    try:
        with (
            open_client(server.port, "foxglove.websocket.v1") as old,
            open_client(server.port) as new,
        ):
            assert (old.subprotocol, new.subprotocol) == (
                "foxglove.websocket.v1",
                "foxglove.sdk.v1",
            )
            handshake(old)
            with pytest.raises(InvalidStatus) as refused:
                connect(f"ws://127.0.0.1:{server.port}", subprotocols=["foxglove.sdk.v1"])  # type: ignore[list-item]
            assert refused.value.response.status_code == 503
            assert server.refused == 1
            server.publish("/robot_description", {"data": "<robot/>"})
        deadline = time.monotonic() + 5
        while server.clients and time.monotonic() < deadline:
            time.sleep(0.02)
        with open_client(server.port) as again:  # a place is free again; latched: sent at once
            channels = handshake(again)
            frame = again.recv(timeout=5)
            assert isinstance(frame, bytes)
            (subscription,) = struct.unpack_from("<I", frame, 1)
            assert channels[subscription]["topic"] == "/robot_description"
            assert json.loads(frame[13:]) == {"data": "<robot/>"}
    finally:
        server.close()


def test_the_layout_is_json_and_uses_live_topics() -> None:
    from katanad.live.server import FORWARDED, LIVE_TOPICS

    text = (ROOT / "config" / "foxglove" / "katanad.json").read_text(encoding="utf-8")
    layout = json.loads(text)
    assert isinstance(layout, dict)
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    used = {t for t in (*LIVE_TOPICS, *FORWARDED, "/campaign/events") if f'"{t}' in text}
    assert {"/campaign/residuals", "/campaign/progress", "/campaign/events", "/tf"} <= used
    for topic in used:
        assert f"`{topic}`" in readme
    # The URDF from the /robot_description topic (a message with a string ``data``, which the 3D
    # panel reads whatever its schema is called): live and replayed from the MCAP alike, where
    # the server parameter does not exist.
    three_d = layout["configById"]["3D!katanad-arm"]
    assert three_d["topics"]["/robot_description"]["visible"] is True
    assert not [k for k, v in three_d["layers"].items() if v.get("sourceType") == "param"]
