"""Issue 26: ``katanad serve`` with ``live.enabled`` streams the arm and the tracker between
campaigns, and a campaign it runs, to a Foxglove WebSocket client. A real ``katanad serve``
subprocess against the in-process emulator, the client written from the protocol."""

from __future__ import annotations

import json
import shutil
import struct
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh
from foxglove_client import Received, fetch_asset, handshake, open_client
from netutil import free_port
from service_fixtures import Service, ask, plan_text, start_service, stop_service, wait_idle

from katanad.interchange.urdf import LINK_NAMES
from katanad.kinematics.katana_description import MESH_URIS
from katanad.telemetry import session_config

PORT = free_port()
#: The mesh the test's share directory lacks.
ABSENT = MESH_URIS[3]


def mesh_bytes(uri: str) -> bytes:
    """A mesh file of the test's own (an empty ASCII STL solid named after the URI)."""
    return f"solid {uri}\nendsolid {uri}\n".encode()


def ros_share(root: Path) -> Path:
    """A ROS share directory holding katana_description's meshes, all but ``ABSENT``, and a
    file beside the package that no URI names."""
    share = root / "share"
    for uri in MESH_URIS:
        path = share / uri.removeprefix("package://")
        path.parent.mkdir(parents=True, exist_ok=True)
        if uri != ABSENT:
            path.write_bytes(mesh_bytes(uri))
    (share / "secret.txt").write_text("not an asset", encoding="utf-8")
    return share


@pytest.fixture(scope="module")
def live_service() -> Iterator[Service]:
    workdir = Path(tempfile.mkdtemp(prefix="katanad-live-"))
    live = {"enabled": True, "port": PORT, "assets": str(ros_share(workdir))}
    service = start_service(workdir, hardware={"live": live})
    try:
        yield service
    finally:
        stop_service(service)
        shutil.rmtree(workdir, ignore_errors=True)


@pytest.fixture(scope="module")
def session(live_service: Service) -> Iterator[zenoh.Session]:
    s = zenoh.open(session_config(connect=[live_service.endpoint], multicast_scouting=False))
    try:
        ask(s, "status")
        yield s
    finally:
        s.close()  # type: ignore[no-untyped-call]


def _watch(seconds: float, until: Any = None) -> Received:
    """Subscribe to every channel and collect for ``seconds`` (or until ``until(got)``)."""
    got = Received()
    with open_client(PORT) as ws:
        got.channels = handshake(ws)
        ws.send(json.dumps({"op": "getParameters", "parameterNames": ["/robot_description"]}))
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline and not (until and until(got)):
            try:
                frame = ws.recv(timeout=0.5)
            except TimeoutError:
                continue
            if isinstance(frame, bytes):
                subscription, _ = struct.unpack_from("<IQ", frame, 1)
                got.messages.append((got.channels[subscription]["topic"], json.loads(frame[13:])))
            elif (doc := json.loads(frame))["op"] == "parameterValues":
                got.parameters.append(doc)
    return got


def test_between_campaigns_the_live_view_shows_the_arm_the_tracked_tool_and_the_urdf(
    live_service: Service,
) -> None:
    got = _watch(10, lambda g: len(g.topic("/tf")) >= 5 and g.parameters)
    joints = got.topic("/joint_states")
    assert joints and len(joints[-1]["name"]) == 5, joints[-1:]
    children = {t["child_frame_id"] for t in got.topic("/tf")[-1]["transforms"]}
    assert set(LINK_NAMES) <= children, children  # the URDF moves with the arm
    assert {"tracker", "tracked_tool"} <= children  # and the tool, where the tracker sees it
    (value,) = got.parameters[0]["parameters"]
    assert value["name"] == "/robot_description" and "<robot" in value["value"]


def test_a_campaign_the_service_runs_is_on_the_live_view(
    live_service: Service, session: zenoh.Session
) -> None:
    quick = {"poses": {"count": 20, "seed": 5}, "verification": {"enabled": False}}
    reply = ask(session, "control/start", plan_text(check={"enabled": False}, **quick))
    assert reply["ok"], reply
    got = _watch(60, lambda g: len(g.topic("/campaign/poses")) >= 3)
    assert len(got.topic("/campaign/poses")) >= 3
    assert got.topic("/campaign/residuals")  # a marker per measured pose as it comes
    assert wait_idle(session, timeout_s=60)["campaign"]["last"]["status"] == "done"


def test_the_meshes_the_urdf_names_are_served_from_the_share_directory_and_nothing_else(
    live_service: Service,
) -> None:
    with open_client(PORT) as ws:
        info = json.loads(ws.recv(timeout=10))
        assert "assets" in info["capabilities"]
        for i, uri in enumerate(MESH_URIS):
            found, data = fetch_asset(ws, uri, i)
            if uri == ABSENT:
                assert not found, uri
            else:
                assert found and data == mesh_bytes(uri), uri
        # Only URIs the URDF names: never a path, inside the share directory or out of it.
        for i, uri in enumerate(
            [
                "package://katana_description/../secret.txt",
                "package://katana_description/meshes/katana/../../../secret.txt",
                f"file://{live_service.config.parent}/katanad.yaml",
            ],
            start=100,
        ):
            assert fetch_asset(ws, uri, i)[0] is False, uri
    log = live_service.log_text()
    assert f"{len(MESH_URIS) - 1} of {len(MESH_URIS)} meshes found under" in log
    assert f"missing: {ABSENT}" in log, log
