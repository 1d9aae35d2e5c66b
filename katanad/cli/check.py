"""``katanad check PLAN.yaml [--out DIR]``: prove the arm, the tracker and the model agree
(``katanad.campaign.check``) before a campaign moves; writes nothing to the arm.

Exit 0 if every check passes, 1 if any fails (``check.md`` says which and why), 2 for bad input.
Ctrl-C or SIGTERM halts the arm (it holds) and ends the check."""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time
from dataclasses import replace
from pathlib import Path
from types import FrameType

from katanad import payloads
from katanad.campaign.check import CheckProgress, run_check, telemetry_state, write_check
from katanad.campaign.directory import campaign_directory, prepare_directory
from katanad.campaign.hardware import Hardware, connect
from katanad.campaign.lock import RobotLock
from katanad.campaign.stop import StopRequested
from katanad.drivers.errors import ArmHaltedError
from katanad.errors import EXIT_FAULT, EXIT_OK, FaultError
from katanad.live.session import add_live_argument, open_live
from katanad.plan import load_plan
from katanad.telemetry import CampaignTelemetry, moving_joints, open_session


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "check", help="check the arm, the tracker and the model agree, before a campaign"
    )
    p.add_argument("plan", type=Path, help="the campaign's plan YAML (its check section)")
    p.add_argument("--out", type=Path, help="directory for check.md and check.json")
    add_live_argument(p)
    p.set_defaults(handler=run)


def _line(done: int, total: int, what: str) -> None:
    end = "\n" if done == total - 1 or not sys.stdout.isatty() else ""
    print(f"\rkatanad check: {done}/{total - 1} stops  {what}".ljust(60), end=end, flush=True)


def _progress(telemetry: CampaignTelemetry, check_id: str) -> CheckProgress:
    """The terminal line, and a campaign's progress (phase ``check``) over Zenoh and the live
    view, as a campaign's check reports it."""
    began = time.monotonic()

    def report(done: int, total: int, what: str) -> None:
        _line(done, total, what)
        elapsed = time.monotonic() - began
        telemetry.publish(
            "campaign/progress",
            payloads.campaign_progress(check_id, "check", done, total - 1, elapsed, None, None),
        )

    return report


def run(args: argparse.Namespace) -> int:
    stop = threading.Event()
    hardware: list[Hardware] = []

    def request_stop(signum: int, _frame: FrameType | None) -> None:
        # Flags only: the arm halts within one driver poll period. set() takes the Event's
        # lock, safe because the main thread never waits on it (campaign.stop.pause polls).
        stop.set()
        for hw in hardware:
            hw.arm.request_halt()

    signal.signal(signal.SIGTERM, request_stop)
    signal.signal(signal.SIGINT, request_stop)
    plan = load_plan(args.plan)
    directory = args.out or campaign_directory(Path(plan.output.directory), f"{plan.robot}-check")
    prepare_directory(directory)
    live = open_live(args.live, plan, args.live_assets)
    session = None
    try:
        session = open_session(plan.zenoh) if plan.zenoh.enabled else None
        telemetry = CampaignTelemetry(session, plan.robot, live.sinks)
        with RobotLock(plan.robot, plan.bus), connect(plan) as hw:
            hardware.append(hw)
            try:
                if hw.arm.needs_homing():
                    hw.arm.home()
                progress = _progress(telemetry, directory.name)
                watched = replace(hw, on_state=moving_joints(telemetry))
                result = run_check(
                    watched, plan, stop, progress, on_state=telemetry_state(telemetry)
                )
            except (StopRequested, ArmHaltedError) as exc:
                if not stop.is_set():
                    raise
                raise FaultError(
                    "check stopped on request; the arm holds where it stopped"
                ) from exc
    finally:
        if session is not None:
            session.close()  # type: ignore[no-untyped-call]
        live.close()
    write_check(directory, result, plan)
    print((directory / "check.md").read_text(encoding="utf-8"), end="")
    print(f"check: {directory / 'check.md'}")
    return EXIT_OK if result.passed else EXIT_FAULT
