"""A Foxglove WebSocket client for the live-view tests, written from the protocol: JSON
``serverInfo``, ``advertise``, ``subscribe``, ``getParameters``; binary message data (opcode
0x01, u32 subscription id, u64 timestamp, payload)."""

from __future__ import annotations

import json
import struct
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import ClientConnection, connect

from katanad.drivers.rotations import matrix_of
from katanad.recording.writer import schema_text


@dataclass
class Received:
    """What a client got: the channels advertised, every message (topic, payload) in order,
    the parameter values it was sent."""

    channels: dict[int, dict[str, Any]] = field(default_factory=dict)
    messages: list[tuple[str, dict[str, Any]]] = field(default_factory=list)
    parameters: list[dict[str, Any]] = field(default_factory=list)

    def topic(self, name: str) -> list[dict[str, Any]]:
        return [payload for topic, payload in self.messages if topic == name]


def open_client(
    port: int, protocol: str = "foxglove.sdk.v1", wait_s: float = 30
) -> ClientConnection:
    """A WebSocket connection to the live view, retried until it listens."""
    deadline = time.monotonic() + wait_s
    while True:
        try:
            return connect(f"ws://127.0.0.1:{port}", subprotocols=[protocol], max_size=None)  # type: ignore[list-item]
        except (OSError, InvalidStatus):
            if time.monotonic() > deadline:
                raise
            time.sleep(0.05)


def handshake(ws: ClientConnection) -> dict[int, dict[str, Any]]:
    """serverInfo, then the advertised channels, all subscribed (subscription id = channel id)."""
    info = json.loads(ws.recv(timeout=10))
    assert info["op"] == "serverInfo"
    assert "parameters" in info["capabilities"]
    advertise = json.loads(ws.recv(timeout=10))
    assert advertise["op"] == "advertise"
    channels = {c["id"]: c for c in advertise["channels"]}
    subscriptions = [{"id": cid, "channelId": cid} for cid in channels]
    ws.send(json.dumps({"op": "subscribe", "subscriptions": subscriptions}))
    return channels


def follow(port: int, on_message: Any = None) -> Received:
    """Connect, subscribe to everything and read until the server closes the connection."""
    got = Received()
    with open_client(port) as ws:
        got.channels = handshake(ws)
        ws.send(
            json.dumps(
                {"op": "getParameters", "parameterNames": ["/robot_description"], "id": "first"}
            )
        )
        try:
            while True:
                frame = ws.recv(timeout=60)
                if isinstance(frame, bytes):
                    assert frame[0] == 0x01
                    subscription, _stamp = struct.unpack_from("<IQ", frame, 1)
                    topic = got.channels[subscription]["topic"]
                    payload = json.loads(frame[13:])
                    got.messages.append((topic, payload))
                    if on_message is not None:
                        on_message(ws, topic, payload)
                else:
                    doc = json.loads(frame)
                    if doc["op"] == "parameterValues":
                        got.parameters.append(doc)
        except ConnectionClosed:
            pass
    return got


def matrix(transform: dict[str, Any]) -> np.ndarray:
    t, r = transform["translation"], transform["rotation"]
    out = np.eye(4)
    out[:3, :3] = matrix_of(np.array([r["w"], r["x"], r["y"], r["z"]]))
    out[:3, 3] = [1000.0 * t["x"], 1000.0 * t["y"], 1000.0 * t["z"]]
    return out


def fetch_asset(ws: ClientConnection, uri: str, request_id: int) -> tuple[bool, bytes]:
    """``fetchAsset``; the reply (opcode 0x04: u32 request id, u8 status 0 ok / 1 error, u32
    error length, the error, the data) as (found, data or the error's text). Message data
    that arrives meanwhile is passed over."""
    ws.send(json.dumps({"op": "fetchAsset", "uri": uri, "requestId": request_id}))
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        frame = ws.recv(timeout=10)
        if isinstance(frame, bytes) and frame[0] == 0x04:
            got_id, status, length = struct.unpack_from("<IBI", frame, 1)
            assert got_id == request_id
            error, data = frame[10 : 10 + length], frame[10 + length :]
            return (True, data) if status == 0 else (False, error)
    raise AssertionError(f"no fetchAsset reply for {uri}")


def assert_advertised(advertised: dict[str, dict[str, Any]], expected: dict[str, str]) -> None:
    """Each topic of ``expected`` advertised with its schema (name -> protocols/schemas text),
    JSON-encoded, with a JSON Schema."""
    for topic, schema in expected.items():
        channel = advertised[topic]
        assert (channel["schemaName"], channel["encoding"], channel["schemaEncoding"]) == (
            schema,
            "json",
            "jsonschema",
        ), topic
        assert json.loads(channel["schema"]) == json.loads(schema_text(schema)), topic
