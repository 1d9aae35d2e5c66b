"""``katanad run-campaign PLAN.yaml [--out DIR] [--resume DIR]``: one campaign, in-process."""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time
from pathlib import Path
from types import FrameType
from typing import Any

from katanad.campaign.runner import Campaign
from katanad.cli.watch import progress_line
from katanad.errors import EXIT_FAULT, EXIT_OK, InputError
from katanad.plan import load_plan
from katanad.telemetry import CampaignTelemetry, open_session


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("run-campaign", help="run a calibration campaign from a plan")
    p.add_argument("plan", type=Path, help="campaign plan YAML (config/plans/README.md)")
    p.add_argument(
        "--out", type=Path, help="campaign directory (default: output.directory/<robot>-<time>)"
    )
    p.add_argument("--resume", type=Path, metavar="DIR", help="continue the campaign in DIR")
    p.set_defaults(handler=run)


class _Terminal:
    """The live progress line: rewritten in place on a terminal, one line per 10 poses otherwise."""

    def __init__(self) -> None:
        self.tty = sys.stdout.isatty()
        self._last = -1

    def __call__(self, progress: dict[str, Any]) -> None:
        final = progress["phase"] != "acquiring"
        if self.tty:
            print("\r" + progress_line(progress), end="\n" if final else "", flush=True)
        elif final or progress["pose"] // 10 != self._last // 10:
            print(progress_line(progress), flush=True)
        self._last = progress["pose"]


def run(args: argparse.Namespace) -> int:
    plan = load_plan(args.plan)
    if args.resume is not None:
        if not args.resume.is_dir():
            raise InputError(f"--resume {args.resume}: no such campaign directory")
        directory = args.resume
    else:
        stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime())
        directory = args.out or Path(plan["output"]["directory"]) / f"{plan.robot}-{stamp}"
        if directory.exists() and any(directory.glob("campaign-*.mcap")):
            raise InputError(
                f"--out {directory}: already holds a campaign; use --resume to continue it"
            )
    stop = threading.Event()

    def request_stop(signum: int, _frame: FrameType | None) -> None:
        print(
            f"\nkatanad run-campaign: {signal.Signals(signum).name}: stopping after this pose",
            file=sys.stderr,
        )
        stop.set()

    signal.signal(signal.SIGTERM, request_stop)
    signal.signal(signal.SIGINT, request_stop)
    session = open_session(plan["zenoh"]) if plan["zenoh"]["enabled"] else None
    telemetry = CampaignTelemetry(session, plan.robot)
    try:
        kwargs: dict[str, Any] = {"telemetry": telemetry, "stop": stop, "progress": _Terminal()}
        campaign = (
            Campaign.resume(directory, **kwargs)
            if args.resume
            else Campaign(plan, directory, **kwargs)
        )
        outcome = campaign.run()
    finally:
        telemetry.close()
        if session is not None:
            session.close()
    print(
        f"campaign {outcome.campaign_id}: {outcome.status}, {outcome.poses_measured}/{outcome.poses_planned} poses"
    )
    if outcome.skipped:
        print(f"skipped poses: {outcome.skipped}")
    if outcome.result is not None:
        errors = outcome.result.validation or outcome.result.calibration_error
        print(
            f"held-out mean |dP|: {errors['before']['dp']:.4f} mm before, {errors['after']['dp']:.4f} mm after"
        )
    if outcome.verification is not None:
        print(outcome.verification.summary())
    print(
        f"written to the arm: {'yes' if outcome.written else 'no'}; report: {directory / 'report.md'}"
    )
    if outcome.status == "done":
        return EXIT_OK
    print(f"katanad run-campaign: {outcome.status}: {outcome.message}", file=sys.stderr)
    if stop.is_set():
        print(
            f"resume with: katanad run-campaign {args.plan} --resume {directory}", file=sys.stderr
        )
        return EXIT_OK
    if outcome.status == "interrupted":
        print(
            f"resume with: katanad run-campaign {args.plan} --resume {directory}", file=sys.stderr
        )
    return EXIT_FAULT
