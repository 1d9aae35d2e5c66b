"""Zenoh: the session configuration and the campaign's publishers (docs/ARCHITECTURE.md §9).

Keys: ``katana/<robot>/campaign/progress``, ``.../campaign/events``, ``.../calibration/result``,
``.../state/joints``, ``.../tracker/pose``; payloads are JSON (schemas in ``protocols/schemas``).
Multicast scouting is off unless a config turns it on, and a session only listens or connects
where it is told. Sessions are closed by their owner in ``finally`` (``close()``), never from
``atexit`` or inside a callback.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Mapping, Sequence
from typing import TYPE_CHECKING, Any, Protocol

import zenoh

from katanad.errors import FaultError, InputError

if TYPE_CHECKING:
    from katanad.arm.interface import JointState


def key(robot: str, suffix: str) -> str:
    return f"katana/{robot}/{suffix}"


def session_config(
    mode: str = "peer",
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    multicast_scouting: bool = False,
    base: zenoh.Config | None = None,
) -> zenoh.Config:
    """A Zenoh config that goes only where it is told (no multicast unless asked). ``base`` (a
    lab's file with TLS and access control) is kept, but these four settings always win, so a
    file cannot widen where katanad listens behind its config's back. Timestamping is always on:
    every sample katanad puts carries the session's HLC timestamp (Zenoh enables it by default
    for routers only), so a subscriber can order and date samples without trusting payloads."""
    config = base or zenoh.Config()
    config.insert_json5("mode", json.dumps(mode))
    config.insert_json5("listen/endpoints", json.dumps(list(listen)))
    config.insert_json5("connect/endpoints", json.dumps(list(connect)))
    config.insert_json5("scouting/multicast/enabled", json.dumps(multicast_scouting))
    config.insert_json5("timestamping/enabled", json.dumps(True))
    return config


class ZenohSettings(Protocol):
    """What a session is opened from: a plan's or the service's ``zenoh`` section."""

    @property
    def mode(self) -> str: ...
    @property
    def listen(self) -> Sequence[str]: ...
    @property
    def connect(self) -> Sequence[str]: ...
    @property
    def multicast_scouting(self) -> bool: ...


def zenoh_config(
    settings: ZenohSettings, config_file: str | None = None, where: str = "zenoh.config_file"
) -> zenoh.Config:
    """The config of a ``zenoh`` section, on top of ``config_file`` (TLS, access control) if
    one is given."""
    base = None
    if config_file:
        try:
            base = zenoh.Config.from_file(str(config_file))
        except (zenoh.ZError, OSError, ValueError) as exc:
            raise InputError(f"{where}: {config_file}: not a usable Zenoh config: {exc}") from None
    return session_config(
        settings.mode, settings.listen, settings.connect, settings.multicast_scouting, base
    )


def open_session(settings: ZenohSettings, config_file: str | None = None) -> zenoh.Session:
    """Open a session from a ``zenoh`` section (and a Zenoh config file)."""
    config = zenoh_config(settings, config_file)
    try:
        return zenoh.open(config)
    except zenoh.ZError as exc:
        raise FaultError(f"zenoh: cannot open a session: {exc}") from None


class TelemetrySink(Protocol):
    """Another listener to a campaign (the live view, ``katanad.live``): told what is published
    and what is recorded, on the campaign's thread; it must return at once and never raise."""

    def published(self, suffix: str, payload: Mapping[str, Any]) -> None: ...
    def recorded(self, topic: str, message: Mapping[str, Any]) -> None: ...


class CampaignTelemetry:
    """Publishes a campaign's progress, events and result; a no-op when ``session`` is None.
    ``sinks`` are told every payload published and (through ``tap``, which the runner hands
    its recorder) every message recorded."""

    def __init__(
        self, session: zenoh.Session | None, robot: str, sinks: Sequence[TelemetrySink] = ()
    ) -> None:
        self.sinks = tuple(sinks)
        self._publishers: dict[str, zenoh.Publisher] = {}
        if session is not None:
            for suffix in (
                "campaign/progress",
                "campaign/events",
                "calibration/result",
                "state/joints",
                "tracker/pose",
            ):
                self._publishers[suffix] = session.declare_publisher(key(robot, suffix))

    def publish(self, suffix: str, payload: Mapping[str, Any]) -> None:
        publisher = self._publishers.get(suffix)
        if publisher is not None:
            publisher.put(json.dumps(payload), encoding=zenoh.Encoding.APPLICATION_JSON)
        for sink in self.sinks:
            sink.published(suffix, payload)

    def tap(self, topic: str, message: Mapping[str, Any]) -> None:
        """A message the campaign's recorder wrote on ``topic``: passed on to the sinks."""
        for sink in self.sinks:
            sink.recorded(topic, message)

    def close(self) -> None:
        for publisher in self._publishers.values():
            publisher.undeclare()
        self._publishers.clear()


#: How often ``moving_joints`` publishes the arm's joints during a move: enough for a 3D view to
#: follow the arm, few enough to cost nothing beside the driver's own polling.
MOVING_JOINTS_HZ = 10.0


def moving_joints(
    telemetry: CampaignTelemetry, rate_hz: float = MOVING_JOINTS_HZ
) -> Callable[[JointState], None]:
    """An ``on_state`` for moves: publishes ``state/joints`` (Zenoh, the live view) at most
    ``rate_hz`` times a second while the arm moves."""
    from katanad import payloads  # the arm's types: only for a campaign, not for every command

    last = -math.inf

    def publish(state: JointState) -> None:
        nonlocal last
        now = time.monotonic()
        if now - last >= 1.0 / rate_hz:
            last = now
            telemetry.publish("state/joints", payloads.joint_state(state))

    return publish
