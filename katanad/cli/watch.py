"""``katanad watch [--robot ID]``: follow a campaign's progress and events over Zenoh."""

from __future__ import annotations

import argparse
import contextlib
import json
import queue
import sys
import time
from typing import Any

import zenoh

from katanad.errors import EXIT_FAULT, EXIT_OK
from katanad.service.config import ServiceZenoh
from katanad.telemetry import key, open_session

FINAL_PHASES = ("done", "failed", "aborted", "interrupted")


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("watch", help="follow a campaign over Zenoh")
    p.add_argument("--robot", default="katana-emu", help="robot id (katana/<robot>/...)")
    p.add_argument("--connect", action="append", help="zenoh endpoint (default tcp/127.0.0.1:7447)")
    p.add_argument("--until-done", action="store_true", help="exit when the campaign ends")
    p.add_argument("--timeout", type=float, default=None, help="give up after this many seconds")
    p.set_defaults(handler=run)


def progress_line(p: dict[str, Any], width: int = 30) -> str:
    done, total = int(p.get("pose", 0)), max(int(p.get("poses", 0)), 1)
    filled = round(width * min(done / total, 1.0))
    eta = p.get("eta_s")
    line = (
        f"[{'#' * filled}{'.' * (width - filled)}] {done}/{total} poses  {p.get('phase', '?')}  "
        f"elapsed {p.get('elapsed_s', 0):.0f} s" + ("" if eta is None else f"  ETA {eta:.0f} s")
    )
    if p.get("last_error"):
        line += f"  last error: {p['last_error']}"
    return line


def run(args: argparse.Namespace) -> int:
    inbox: queue.Queue[tuple[str, dict[str, Any]]] = queue.Queue()

    def receive(sample: zenoh.Sample) -> None:
        with contextlib.suppress(ValueError):  # not JSON: not ours; never die in a callback
            inbox.put((str(sample.key_expr), json.loads(sample.payload.to_bytes())))

    session = open_session(
        ServiceZenoh(listen=(), connect=tuple(args.connect or ["tcp/127.0.0.1:7447"]))
    )
    tty = sys.stdout.isatty()
    deadline = None if args.timeout is None else time.monotonic() + args.timeout
    try:
        session.declare_subscriber(key(args.robot, "campaign/**"), receive)
        print(f"watching {key(args.robot, 'campaign')} ...", flush=True)
        while deadline is None or time.monotonic() < deadline:
            try:
                topic, payload = inbox.get(timeout=0.2)
            except queue.Empty:
                continue
            if topic.endswith("/events"):
                where = (
                    "" if payload.get("pose_index") is None else f" (pose {payload['pose_index']})"
                )
                print(
                    ("\n" if tty else "")
                    + f"{payload.get('kind')}: {payload.get('message')}{where}",
                    flush=True,
                )
            else:
                print(
                    ("\r" if tty else "") + progress_line(payload),
                    end="" if tty else "\n",
                    flush=True,
                )
                if args.until_done and payload.get("phase") in FINAL_PHASES:
                    if tty:
                        print()
                    return EXIT_OK if payload["phase"] == "done" else EXIT_FAULT
        print("katanad watch: timed out", file=sys.stderr)
        return EXIT_FAULT
    finally:
        session.close()
