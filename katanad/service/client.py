"""The client side of the service: status, start and abort queries, and following a campaign.

Used by ``katanad run-campaign PLAN --daemon`` and ``katanad abort``. The session goes only to
the endpoints given (default ``tcp/127.0.0.1:7447``), multicast scouting off.
"""

from __future__ import annotations

import contextlib
import json
import queue
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import yaml
import zenoh

from katanad.errors import FaultError
from katanad.service.config import ServiceZenoh
from katanad.telemetry import key, open_session

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"


class ServiceClient:
    """One Zenoh session to a service's robot; ``close()`` it (or use ``with``)."""

    def __init__(
        self,
        robot: str,
        connect: Sequence[str] | None = None,
        zenoh_config: Path | None = None,
    ) -> None:
        self.robot = robot
        self.endpoints = list(connect or [DEFAULT_ENDPOINT])
        self.session = open_session(
            ServiceZenoh(listen=(), connect=tuple(self.endpoints)),
            None if zenoh_config is None else str(zenoh_config),
        )
        self.inbox: queue.Queue[tuple[str, dict[str, Any]]] = queue.Queue()
        self._subscriber: Any = None

    def __enter__(self) -> ServiceClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self.session.close()

    def follow(self) -> None:
        """Queue the campaign's progress and events from now on (before a start: none missed)."""

        def receive(sample: zenoh.Sample) -> None:
            with contextlib.suppress(ValueError):  # not JSON: not ours; never die in a callback
                self.inbox.put((str(sample.key_expr), json.loads(sample.payload.to_bytes())))

        self._subscriber = self.session.declare_subscriber(key(self.robot, "campaign/**"), receive)

    def query(self, suffix: str, payload: str | None = None, timeout_s: float = 10.0) -> Any:
        """The JSON reply of the service's queryable ``suffix``; FaultError if none answers."""
        selector = key(self.robot, suffix)
        deadline = time.monotonic() + timeout_s
        while True:  # the session needs a moment to find the service after opening
            replies = list(self.session.get(selector, payload=payload, timeout=min(timeout_s, 5.0)))
            for reply in replies:
                if reply.ok is not None:
                    return json.loads(reply.ok.payload.to_bytes())
                if reply.err is not None:
                    raise FaultError(f"{selector}: {reply.err.payload.to_string()}")
            if time.monotonic() >= deadline:
                break
            time.sleep(0.2)
        raise FaultError(
            f"no katanad service answers {selector} on {', '.join(self.endpoints)} "
            "(is it running, with control.enabled for control keys?)"
        )

    def control(self, action: str, payload: str) -> Any:
        """The reply of ``control/<action>``; a service without control says so at once.

        A start's plan that leaves ``robot`` to its default gets the robot this client
        addresses written in: the service starts only plans that name its robot."""
        status = self.query("status")
        if not status.get("control", {}).get("enabled"):
            raise FaultError(
                f"the {self.robot} service does not take campaign control over Zenoh "
                "(control.enabled is false in its config)"
            )
        if action == "start":
            doc = yaml.safe_load(payload)
            if isinstance(doc, dict) and "robot" not in doc:
                payload = yaml.safe_dump({"robot": self.robot, **doc}, sort_keys=False)
        return self.query(f"control/{action}", payload)


def follow_campaign(
    client: ServiceClient,
    campaign_id: str,
    on_message: Any,
    timeout_s: float | None = None,
    final_phases: Sequence[str] = ("done", "failed", "aborted", "interrupted"),
) -> dict[str, Any]:
    """Pass the campaign's progress and events to ``on_message(topic, payload)`` until it ends;
    returns the service's record of it (``status.campaign.last``). A campaign whose final
    progress was missed is noticed by asking ``status`` when the stream falls silent."""
    deadline = None if timeout_s is None else time.monotonic() + timeout_s
    while deadline is None or time.monotonic() < deadline:
        try:
            topic, payload = client.inbox.get(timeout=2.0)
        except queue.Empty:
            campaign = client.query("status")["campaign"]
            if campaign["running"] and campaign["id"] == campaign_id:
                continue
            break
        if payload.get("campaign_id") != campaign_id:
            continue
        on_message(topic, payload)
        if topic.endswith("/progress") and payload.get("phase") in final_phases:
            break
    else:
        raise FaultError(f"campaign {campaign_id} still running after {timeout_s} s")
    while True:  # the service files the outcome a moment after the last progress message
        campaign = client.query("status")["campaign"]
        if not campaign["running"] or campaign["id"] != campaign_id:
            last: dict[str, Any] = campaign.get("last") or {}
            return last if last.get("id") == campaign_id else {"id": campaign_id}
        time.sleep(0.1)
