"""Campaign telemetry over a real Zenoh session on loopback, followed by `katanad watch`."""

from __future__ import annotations

import subprocess
import sys
import threading
import time

import zenoh
from netutil import free_port

from katanad.telemetry import CampaignTelemetry, session_config


def test_watch_follows_progress_and_events_to_the_end() -> None:
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    session = zenoh.open(session_config(listen=[endpoint]))
    telemetry = CampaignTelemetry(session, "katana-test")
    watcher = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "katanad",
            "watch",
            "--robot",
            "katana-test",
            "--connect",
            endpoint,
            "--until-done",
            "--timeout",
            "60",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    lines: list[str] = []
    reader = threading.Thread(
        target=lambda: lines.extend(iter(watcher.stdout.readline, "")), daemon=True
    )  # type: ignore[union-attr]
    reader.start()
    try:
        deadline = time.monotonic() + 30
        i = 0
        # Publish until the watcher has joined and shows a progress line.
        while not any("poses" in line for line in lines) and time.monotonic() < deadline:
            telemetry.publish(
                "campaign/progress",
                {
                    "campaign_id": "c1",
                    "phase": "acquiring",
                    "pose": i % 10,
                    "poses": 10,
                    "elapsed_s": 1.0,
                    "eta_s": 9.0,
                    "last_error": None,
                },
            )
            i += 1
            time.sleep(0.1)
        telemetry.publish(
            "campaign/events",
            {"kind": "pose-skipped", "message": "markers occluded", "pose_index": 4},
        )
        time.sleep(0.2)
        telemetry.publish(
            "campaign/progress",
            {
                "campaign_id": "c1",
                "phase": "done",
                "pose": 10,
                "poses": 10,
                "elapsed_s": 12.0,
                "eta_s": 0.0,
                "last_error": None,
            },
        )
        assert watcher.wait(timeout=30) == 0
    finally:
        if watcher.poll() is None:
            watcher.kill()
        telemetry.close()
        session.close()
    reader.join(timeout=5)
    text = "".join(lines)
    assert "pose-skipped: markers occluded (pose 4)" in text
    assert "10/10 poses  done" in text
