"""Zenoh samples from katanad carry the publishing session's timestamp (HLC), on loopback."""

from __future__ import annotations

import json
import queue
from datetime import UTC, datetime

import zenoh
from netutil import free_port

from katanad.plan import validate
from katanad.telemetry import CampaignTelemetry, open_session, session_config

ROBOT = "katana-ts"


def test_campaign_telemetry_samples_carry_the_sessions_timestamp() -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    # The publisher opens its session exactly as a plan's or the service's zenoh section does.
    publisher = open_session(validate({"zenoh": {"listen": [endpoint]}}).zenoh)
    try:
        subscriber = zenoh.open(session_config(connect=[endpoint]))
        try:
            received: queue.Queue[zenoh.Sample] = queue.Queue()
            sub = subscriber.declare_subscriber(f"katana/{ROBOT}/**", received.put)
            telemetry = CampaignTelemetry(publisher, ROBOT)
            try:
                before = datetime.now(UTC)
                sample = None
                for i in range(50):  # until the subscription has reached the publisher
                    telemetry.publish("campaign/progress", {"phase": "acquiring", "done": i})
                    try:
                        sample = received.get(timeout=0.1)
                        break
                    except queue.Empty:
                        continue
                assert sample is not None, "no sample arrived over loopback"
                # A second one, later. Progress is published best-effort (congestion control
                # drops under load), so a put may be lost: put again until one arrives.
                later = None
                for i in range(50):
                    telemetry.publish("campaign/progress", {"phase": "acquiring", "done": 100 + i})
                    try:
                        later = received.get(timeout=0.1)
                        break
                    except queue.Empty:
                        continue
                assert later is not None, "no second sample arrived over loopback"
                after = datetime.now(UTC)
            finally:
                telemetry.close()
                sub.undeclare()
            for got in (sample, later):
                assert json.loads(got.payload.to_bytes())["phase"] == "acquiring"
                stamp = got.timestamp
                assert stamp is not None, "sample without a timestamp"
                assert str(stamp.get_id()) == str(publisher.info.zid())  # the publisher's clock
                assert (
                    before.timestamp() - 1 <= stamp.get_time().timestamp() <= after.timestamp() + 1
                )
            assert sample.timestamp is not None and later.timestamp is not None
            assert later.timestamp.get_time() > sample.timestamp.get_time()
        finally:
            subscriber.close()
    finally:
        publisher.close()
