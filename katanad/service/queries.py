"""The service's Zenoh queryables: ``status``, and with control enabled ``control/start`` and
``control/abort``.

Queries are polled from the queryables' FIFO channels by the main loop (``serve()``), so no
Zenoh callback ever does work. Replies are JSON on the queryable's own key, so a wildcard query
tells who answered. Control moves the arm, so it acts only on a request addressed to it: a query
on the control key itself (no wildcard: ``katana/**`` is what discovery tools send). A wildcard
query gets no answer from the control keys (discovery sees ``status`` only); a malformed request
on the exact key is refused, changes nothing, and is logged and published on
``.../campaign/events`` (kind ``refused``).
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Callable, Mapping
from typing import Any

import zenoh

from katanad import payloads
from katanad.errors import REPORTED, InputError, exit_code
from katanad.interchange.yaml_input import check_size
from katanad.telemetry import CampaignTelemetry, key

log = logging.getLogger("katanad.service")

#: A query's handler: its reply (``status`` answers with the status, control with a
#: ``katanad.ControlReply``). An error it raises becomes a refusal.
Handler = Callable[[zenoh.Query], dict[str, Any]]


def payload_text(query: zenoh.Query) -> str:
    """The query's payload as text ('' for none)."""
    if query.payload is None:
        return ""
    data = query.payload.to_bytes()
    check_size(len(data), "request")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        raise InputError("request: the payload is not UTF-8 text") from None


def _reply(query: zenoh.Query, own_key: str, payload: Mapping[str, Any]) -> None:
    """Answer on the queryable's own key, not the query's: replies to ``katana/*/status`` from
    two robots then differ by key, and consolidation cannot merge them into one."""
    try:
        query.reply(own_key, json.dumps(payload), encoding=zenoh.Encoding.APPLICATION_JSON)
    except zenoh.ZError as exc:  # the querier gave up (timeout): nothing to tell it any more
        log.warning("reply to %s on %s not delivered: %s", query.key_expr, own_key, exc)
    finally:
        query.drop()


class Queries:
    """The queryables of ``handlers`` (by key suffix), declared on ``session`` for ``robot``."""

    def __init__(
        self,
        session: zenoh.Session,
        robot: str,
        handlers: Mapping[str, Handler],
        telemetry: CampaignTelemetry,
    ) -> None:
        self.robot = robot
        self._handlers = dict(handlers)
        self._telemetry = telemetry
        self._queryables = {
            name: session.declare_queryable(key(robot, name)) for name in self._handlers
        }

    def close(self) -> None:
        for queryable in self._queryables.values():
            queryable.undeclare()

    def serve(self) -> None:
        """Answer every query waiting."""
        for name, queryable in self._queryables.items():
            own_key = key(self.robot, name)
            while (query := queryable.try_recv()) is not None:
                if name != "status" and str(query.key_expr) != own_key:
                    self._unaddressed(name, query)
                    continue
                try:
                    payload = self._handlers[name](query)
                except REPORTED as exc:
                    payload = payloads.control_refused(str(exc), exit_code(exc))
                except Exception as exc:  # a bug must not take the service down mid-campaign
                    log.exception("%s query failed", name)
                    payload = payloads.control_refused(f"internal error: {exc!r}", 1)
                if name != "status" and not payload["ok"]:
                    self._refused(name, payload["error"])
                _reply(query, own_key, payload)

    def _unaddressed(self, name: str, query: zenoh.Query) -> None:
        """A wildcard query reached a control key: discovery (no payload) or a request sent to
        no key in particular. Either way no answer: only the status key answers a wildcard."""
        try:
            if query.payload is None or not query.payload.to_bytes():
                log.debug("%s: discovery query on %s left to status", name, query.key_expr)
                return
            self._refused(
                name,
                f"a query on {query.key_expr} is not addressed to {key(self.robot, name)}; "
                "control acts only on a query on its exact key",
            )
        finally:
            query.drop()

    def _refused(self, name: str, error: str) -> None:
        """Every refused control request is logged and published, so an operator sees who
        tried what even when the asker does not report it."""
        log.warning("%s refused: %s", name, error)
        self._telemetry.publish(
            "campaign/events",
            payloads.campaign_event("refused", f"{name}: {error}", stamp=time.time()),
        )
