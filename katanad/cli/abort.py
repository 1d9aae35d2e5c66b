"""``katanad abort [--robot ID] [--connect EP]``: stop the campaign a service is running.

The arm quick-stops at once (within 2 s in every phase) and holds; the recording is closed and the
campaign can be resumed. Waits (``--timeout``) until the service reports the campaign ended.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from katanad.cli.watch import FINAL_PHASES, progress_line
from katanad.errors import EXIT_FAULT, EXIT_OK
from katanad.service.client import ServiceClient, follow_campaign


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("abort", help="abort the campaign a katanad service is running")
    p.add_argument("--robot", default="katana-emu", help="robot id (katana/<robot>/...)")
    p.add_argument("--connect", action="append", help="zenoh endpoint (default tcp/127.0.0.1:7447)")
    p.add_argument(
        "--zenoh-config",
        type=Path,
        metavar="FILE",
        help="Zenoh JSON5 config for TLS / access control (docs/LAB.md)",
    )
    p.add_argument(
        "--campaign", help="abort only if this campaign id is the one running (default: any)"
    )
    p.add_argument(
        "--timeout", type=float, default=60.0, help="wait this long for the campaign to end"
    )
    p.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    with ServiceClient(args.robot, args.connect, args.zenoh_config) as client:
        client.follow()
        payload = json.dumps({"campaign_id": args.campaign or "all"})
        reply = client.control("abort", payload)
        if not reply.get("ok"):
            print(f"katanad abort: refused: {reply.get('error')}", file=sys.stderr)
            return int(reply.get("exit_code", EXIT_FAULT))
        campaign_id = reply["campaign_id"]
        print(f"campaign {campaign_id}: {reply.get('message', 'abort requested')}", flush=True)

        def show(topic: str, payload: dict[str, Any]) -> None:
            if topic.endswith("/progress") and payload.get("phase") in FINAL_PHASES:
                print(progress_line(payload), flush=True)

        last = follow_campaign(client, campaign_id, show, args.timeout, FINAL_PHASES)
        print(
            f"campaign {campaign_id}: {last.get('status', 'ended')}, "
            f"{last.get('poses_measured')}/{last.get('poses_planned')} poses; the arm holds; "
            f"recording in {last.get('directory')}"
        )
        return EXIT_OK
