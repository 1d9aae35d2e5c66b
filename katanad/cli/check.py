"""``katanad check PLAN.yaml [--out DIR]``: prove the arm, the tracker and the model agree
(``katanad.campaign.check``) before a campaign moves; writes nothing to the arm.

Exit 0 if every check passes, 1 if any fails (``check.md`` says which and why), 2 for bad input.
Ctrl-C or SIGTERM halts the arm (it holds) and ends the check."""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from pathlib import Path
from types import FrameType

from katanad.campaign.check import run_check, write_check
from katanad.campaign.directory import campaign_directory, prepare_directory
from katanad.campaign.hardware import Hardware, connect
from katanad.campaign.lock import RobotLock
from katanad.campaign.stop import StopRequested
from katanad.drivers.errors import ArmHaltedError
from katanad.errors import EXIT_FAULT, EXIT_OK, FaultError
from katanad.plan import load_plan


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "check", help="check the arm, the tracker and the model agree, before a campaign"
    )
    p.add_argument("plan", type=Path, help="the campaign's plan YAML (its check section)")
    p.add_argument("--out", type=Path, help="directory for check.md and check.json")
    p.set_defaults(handler=run)


def _line(done: int, total: int, what: str) -> None:
    end = "\n" if done == total - 1 or not sys.stdout.isatty() else ""
    print(f"\rkatanad check: {done}/{total - 1} stops  {what}".ljust(60), end=end, flush=True)


def run(args: argparse.Namespace) -> int:
    stop = threading.Event()
    hardware: list[Hardware] = []

    def request_stop(signum: int, _frame: FrameType | None) -> None:
        stop.set()  # flags only: the arm halts within one driver poll period
        for hw in hardware:
            hw.arm.request_halt()

    signal.signal(signal.SIGTERM, request_stop)
    signal.signal(signal.SIGINT, request_stop)
    plan = load_plan(args.plan)
    directory = args.out or campaign_directory(Path(plan.output.directory), f"{plan.robot}-check")
    prepare_directory(directory)
    with RobotLock(plan.robot, plan.bus), connect(plan) as hw:
        hardware.append(hw)
        try:
            if hw.arm.needs_homing():
                hw.arm.home()
            result = run_check(hw, plan, stop, _line)
        except (StopRequested, ArmHaltedError) as exc:
            if not stop.is_set():
                raise
            raise FaultError("check stopped on request; the arm holds where it stopped") from exc
    write_check(directory, result, plan)
    print((directory / "check.md").read_text(encoding="utf-8"), end="")
    print(f"check: {directory / 'check.md'}")
    return EXIT_OK if result.passed else EXIT_FAULT
