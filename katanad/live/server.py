"""The live view's WebSocket server, on foxglove-sdk (the Foxglove WebSocket protocol).

Its own ``foxglove.Context``, so nothing katanad logs here reaches the SDK's global context (or
any MCAP sink someone opens on it). Every channel is JSON with a JSON Schema from
``protocols/schemas`` (``LIVE_TOPICS``; the recorded topics keep the recording's schemas,
``katanad.recording.writer.TOPICS``). ``publish`` hands a message to the SDK and returns: the
SDK's Rust threads encode it per client and send it, each client with its own bounded queue
(``BACKLOG`` messages; when it is full the oldest message is dropped, so a client that reads
slowly or not at all loses messages, never slows the publisher). The latest message of each
state topic (``LATCHED``) is sent again when a client subscribes, so a client that connects
mid-campaign sees the arm, the residuals, the progress and the URDF at once. The URDF is also the
server parameter ``/robot_description``, which Foxglove's 3D panel reads by default.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections.abc import Callable, Mapping
from typing import Any

import foxglove
from foxglove.websocket import Capability, ChannelView, Client, ServerListener

from katanad.errors import InputError
from katanad.live.assets import MeshAssets
from katanad.live.gate import ClientGate
from katanad.recording.writer import TOPICS, schema_text

log = logging.getLogger(__name__)

#: The live view's own topics -> JSON Schema names.
LIVE_TOPICS: Mapping[str, str] = {
    "/tf": "foxglove.FrameTransforms",
    "/joint_states": "katanad.JointStates",
    "/campaign/progress": "katanad.CampaignProgress",
}
#: Recorded topics served as recorded, the URDF and the residual scene among them
#: (``katanad.recording.scene``). Not ``/tf`` nor ``/arm/frames``: the live view's own ``/tf``
#: has every link frame, and follows the arm during moves too.
FORWARDED: Mapping[str, str] = {t: s for t, s in TOPICS.items() if t not in ("/tf", "/arm/frames")}
#: Topics whose latest message a subscribing client gets at once.
LATCHED = frozenset(
    {"/tf", "/joint_states", "/campaign/progress", "/campaign/residuals", "/campaign/residual_mm"}
    | {"/robot_description"}
)
#: Messages buffered per client before its oldest is dropped.
BACKLOG = 256
ROBOT_DESCRIPTION = "/robot_description"


class LiveServer:
    """The server: the SDK's on a private loopback port, behind a ``ClientGate`` on
    ``host:port`` that admits ``max_clients``. ``close()`` in ``finally``."""

    def __init__(
        self,
        host: str,
        port: int,
        max_clients: int,
        name: str = "katanad",
        assets: MeshAssets | None = None,
    ) -> None:
        self._lock = threading.Lock()
        self._latest: dict[str, bytes | Callable[[], Mapping[str, Any]]] = {}
        self._parameters: dict[str, str] = {}
        self._context = foxglove.Context()
        self._channels = {
            topic: foxglove.Channel(
                topic,
                schema=foxglove.Schema(
                    name=schema, encoding="jsonschema", data=schema_text(schema).encode()
                ),
                message_encoding="json",
                context=self._context,
            )
            for topic, schema in {**LIVE_TOPICS, **FORWARDED}.items()
        }
        self._server = foxglove.start_server(
            name=name,
            host="127.0.0.1",
            port=0,
            capabilities=[Capability.Parameters],
            server_listener=_Listener(self),
            # Advertised only with a mesh directory: without one a client resolves the URDF's
            # package:// URIs itself (Foxglove desktop from its ROS package path).
            asset_handler=assets.fetch if assets is not None and assets.share else None,
            context=self._context,
            message_backlog_size=BACKLOG,
        )
        try:
            self._gate = ClientGate(host, port, self._server.port, max_clients)
        except OSError as exc:
            self._server.stop()
            raise InputError(
                f"--live {host}:{port}: cannot listen: {exc.strerror or exc}"
            ) from None
        self.host = host
        self.port = self._gate.port

    @property
    def clients(self) -> int:
        """Clients connected now (through the gate)."""
        return self._gate.clients

    @property
    def refused(self) -> int:
        """Clients refused so far (``max_clients`` were connected)."""
        return self._gate.refused

    def publish(
        self,
        topic: str,
        payload: Mapping[str, Any],
        latest: Callable[[], Mapping[str, Any]] | None = None,
    ) -> None:
        """``payload`` on ``topic`` to every subscribed client; returns at once. A latched
        topic's subscriber gets ``payload`` again, or what ``latest()`` builds then (an update
        that adds to a scene: the whole scene)."""
        data = json.dumps(payload, separators=(",", ":")).encode()
        if topic in LATCHED:
            with self._lock:
                self._latest[topic] = data if latest is None else latest
        self._channels[topic].log(data, log_time=time.time_ns())

    def set_parameter(self, name: str, value: str) -> None:
        with self._lock:
            self._parameters[name] = value
        self._server.publish_parameter_values([foxglove.Parameter(name, value=value)])

    def close(self) -> None:
        self._server.stop()  # first: its clients get a close frame through the gate
        self._gate.close()
        for channel in self._channels.values():
            channel.close()

    # -- the SDK's callbacks (its threads, holding the GIL): quick, never raising -------------

    def _subscribed(self, topic: str) -> None:
        with self._lock:
            data = self._latest.get(topic)
        if callable(data):
            data = json.dumps(data(), separators=(",", ":")).encode()
        if data is not None:  # everyone subscribed gets it again: harmless for a state topic
            self._channels[topic].log(data, log_time=time.time_ns())

    def _parameter_values(self, names: list[str]) -> list[foxglove.Parameter]:
        with self._lock:
            wanted = names or list(self._parameters)
            found = [(n, self._parameters[n]) for n in wanted if n in self._parameters]
        return [foxglove.Parameter(n, value=v) for n, v in found]


class _Listener(ServerListener):
    def __init__(self, server: LiveServer) -> None:
        self._server = server

    def on_subscribe(self, client: Client, channel: ChannelView) -> None:
        try:
            self._server._subscribed(channel.topic)
        except Exception:  # a callback must never take the SDK's thread down
            log.exception("live view: re-sending %s", channel.topic)

    def on_get_parameters(
        self, client: Client, param_names: list[str], request_id: str | None = None
    ) -> list[foxglove.Parameter]:
        return self._server._parameter_values(param_names)

    def on_set_parameters(
        self,
        client: Client,
        parameters: list[foxglove.Parameter],
        request_id: str | None = None,
    ) -> list[foxglove.Parameter]:
        return self._server._parameter_values([])  # read-only: the values as they are
