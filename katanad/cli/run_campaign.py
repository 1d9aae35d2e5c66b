"""``katanad run-campaign PLAN.yaml [--out DIR] [--resume DIR]``: one campaign, in-process.

``--daemon [--connect EP] [--robot ID]``: submit the plan to a running ``katanad serve`` instead
and follow the campaign there until it ends.
"""

from __future__ import annotations

import argparse
import contextlib
import signal
import sys
import threading
from collections.abc import Callable
from pathlib import Path
from types import FrameType
from typing import Any

import yaml

from katanad.campaign.directory import campaign_directory
from katanad.campaign.outcome import Outcome
from katanad.campaign.runner import Campaign
from katanad.cli.params import restore_command
from katanad.cli.watch import progress_line
from katanad.errors import EXIT_FAULT, EXIT_OK, InputError
from katanad.interchange.yaml_input import read_yaml
from katanad.live.session import add_live_argument, open_live
from katanad.plan import Plan, load_plan
from katanad.service.client import ServiceClient, follow_campaign
from katanad.telemetry import CampaignTelemetry, open_session


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("run-campaign", help="run a calibration campaign from a plan")
    p.add_argument("plan", type=Path, help="campaign plan YAML (config/plans/README.md)")
    p.add_argument(
        "--out", type=Path, help="campaign directory (default: output.directory/<robot>-<time>)"
    )
    p.add_argument("--resume", type=Path, metavar="DIR", help="continue the campaign in DIR")
    p.add_argument(
        "--skip-check",
        action="store_true",
        help="measure without the arm check first (katanad check; the report says so)",
    )
    p.add_argument(
        "--daemon",
        action="store_true",
        help="submit the plan to a running `katanad serve` and follow the campaign there",
    )
    p.add_argument(
        "--connect",
        action="append",
        metavar="EP",
        help="with --daemon: the service's zenoh endpoint (default tcp/127.0.0.1:7447)",
    )
    p.add_argument(
        "--zenoh-config",
        type=Path,
        metavar="FILE",
        help="Zenoh JSON5 config for TLS / access control (docs/LAB.md)",
    )
    p.add_argument("--robot", help="with --daemon: the service's robot id (default: the plan's)")
    add_live_argument(p)
    p.set_defaults(handler=run)


class _Terminal:
    """The live progress line: rewritten in place on a terminal, one line per 10 poses otherwise."""

    def __init__(self) -> None:
        self.tty = sys.stdout.isatty()
        self._last = -1

    def __call__(self, progress: dict[str, Any]) -> None:
        final = progress["phase"] != "acquiring" and not progress["phase"].startswith("iso9283")
        if self.tty:
            print("\r" + progress_line(progress), end="\n" if final else "", flush=True)
        elif final or progress["pose"] // 10 != self._last // 10:
            print(progress_line(progress), flush=True)
        self._last = progress["pose"]


def run(args: argparse.Namespace) -> int:
    if args.daemon:
        return _run_on_service(args)
    if args.connect or args.robot or args.zenoh_config:
        raise InputError("--connect, --robot and --zenoh-config go with --daemon")
    return run_locally(args, "run-campaign")


def run_locally(
    args: argparse.Namespace,
    command: str,
    iso9283_only: bool = False,
    adjust: Callable[[Plan], Plan] | None = None,
    resumed: Callable[[Plan], None] | None = None,
) -> int:
    """One campaign in this process (``args``: ``plan``, ``out``, ``resume``), its progress on
    the terminal and over Zenoh, its summary printed; ``iso9283_only``: `katanad iso9283`'s
    test, with ``adjust`` applied to a new test's plan and ``resumed`` (raising InputError)
    checking a resumed one's."""
    stop = threading.Event()
    campaign: Campaign | None = None

    def request_stop(signum: int, _frame: FrameType | None) -> None:
        # Flags only (the main thread may be in the middle of printing or of a bus call): the
        # campaign halts the arm within one driver poll period. set() takes the Event's lock,
        # which is safe because the main thread never waits on the Event
        # (katanad.campaign.stop.pause polls it).
        stop.set()
        if campaign is not None:
            campaign.request_stop()

    # First, before the plan is read or anything connects: a stop is never a traceback.
    signal.signal(signal.SIGTERM, request_stop)
    signal.signal(signal.SIGINT, request_stop)
    plan = load_plan(args.plan)
    if adjust is not None and args.resume is None:
        plan = adjust(plan)
    if args.resume is not None:
        if not args.resume.is_dir():
            raise InputError(f"--resume {args.resume}: no such campaign directory")
        directory = args.resume
    else:
        directory = args.out or campaign_directory(Path(plan.output.directory), plan.robot)
        if directory.exists() and any(directory.glob("campaign-*.mcap")):
            raise InputError(
                f"--out {directory}: already holds a campaign; use --resume to continue it"
            )
    # What this start makes, to be taken away again if it is refused before it records anything.
    made = not directory.exists()
    plan_written = args.resume is None and not (directory / "plan.yaml").exists()
    live = open_live(
        getattr(args, "live", None), plan, getattr(args, "live_assets", None)
    )  # issue 26
    session = open_session(plan.zenoh) if plan.zenoh.enabled else None
    telemetry = CampaignTelemetry(session, plan.robot, live.sinks)
    try:
        kwargs: dict[str, Any] = {
            "telemetry": telemetry,
            "stop": stop,
            "progress": _Terminal(),
            "iso9283_only": iso9283_only,
            "skip_check": getattr(args, "skip_check", False),
        }
        campaign = (
            Campaign.resume(directory, **kwargs)
            if args.resume
            else Campaign(plan, directory, **kwargs)
        )
        if args.resume and resumed is not None:
            resumed(campaign.plan)
        if args.resume and campaign.finished():
            failure = campaign.failure()
            state = "already done" if failure is None else "already ended (failed)"
            print(
                f"campaign {campaign.campaign_id}: {state}, nothing to resume; "
                f"report: {directory / 'report.md'}"
            )
            if failure is None:
                return EXIT_OK
            print(f"katanad {command}: failed: {failure}", file=sys.stderr)
            return EXIT_FAULT
        outcome = campaign.run()
    except BaseException:
        _discard_unrecorded(directory, made, plan_written)
        raise
    finally:
        telemetry.close()
        live.close()
        if session is not None:
            session.close()
    what = "ISO 9283 test" if iso9283_only else "campaign"
    print(
        f"{what} {outcome.campaign_id}: {outcome.status}, {outcome.poses_measured}/{outcome.poses_planned} poses"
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
    for model, test in outcome.iso9283.items():
        worst = max(test["poses"].items(), key=lambda item: item[1]["AP_mm"])
        rp = max(row["RP_mm"] for row in test["poses"].values())
        print(
            f"ISO 9283 ({model} model): AP up to {worst[1]['AP_mm']:.4f} mm ({worst[0]}), "
            f"RP up to {rp:.4f} mm"
        )
    report = directory / "report.md"
    if iso9283_only:
        print(f"report: {report if report.exists() else 'none (the test did not end)'}")
    else:
        print(
            f"written to the arm: {_written_text(outcome)}; report: {_report_text(outcome, report)}"
        )
    left_changed = outcome.write_failure is not None and not outcome.write_failure.unchanged
    if left_changed or (outcome.rejected is not None and not outcome.put_back):
        print(
            "katanad run-campaign: to put back the set the arm held before the campaign: "
            + restore_command(directory / "params-before.yaml", directory / "plan.yaml"),
            file=sys.stderr,
        )
    if outcome.status == "done":
        return EXIT_OK
    print(f"katanad {command}: {outcome.status}: {outcome.message}", file=sys.stderr)
    if stop.is_set() or outcome.status == "interrupted":
        print(f"resume with: katanad {command} {args.plan} --resume {directory}", file=sys.stderr)
    elif outcome.write_failure is not None:
        # The measurements and the calibration are kept: a resume only writes back again.
        print(
            f"katanad {command}: once the write-back's cause is fixed, retry it with: "
            f"katanad {command} {args.plan} --resume {directory} (it writes back, verifies and "
            "reports again; nothing is measured again)",
            file=sys.stderr,
        )
    return EXIT_OK if stop.is_set() else EXIT_FAULT


def _discard_unrecorded(directory: Path, made: bool, plan_written: bool) -> None:
    """Take away what a start that ended before recording anything left of its own: the plan it
    wrote, and the directory if it made it (and nothing else has come into it since)."""
    if any(directory.glob("campaign-*.mcap")):
        return
    with contextlib.suppress(OSError):
        if plan_written:
            (directory / "plan.yaml").unlink(missing_ok=True)
        if made:
            directory.rmdir()


def _report_text(outcome: Outcome, report: Path) -> str:
    """Where the campaign's report is: never "none" for a campaign that calibrated."""
    if outcome.result is None:
        if report.exists():
            return f"{report} (an earlier run's: this one ended before calibrating)"
        return "none (the campaign ended before calibrating)"
    if report.exists():
        return str(report)
    return "none: it could not be written (the calibration is in the recording)"


def _written_text(outcome: Outcome) -> str:
    """Never "no" for an arm a failed write-back left holding part of the new set."""
    failure = outcome.write_failure
    if outcome.rejected is not None:
        if outcome.put_back:
            return (
                "no: written, then REJECTED by verification and the model the arm held before "
                "the campaign written back"
            )
        return "yes, REJECTED by verification, and NOT put back: the arm holds the rejected model"
    if outcome.written:
        return "yes"
    if failure is None:
        return "no"
    if failure.unchanged:
        return "no (the write-back failed and was rolled back: the old set in every node)"
    return f"NOT COMPLETELY: {failure.describe()}"


def _run_on_service(args: argparse.Namespace) -> int:
    """``--daemon``: the plan is validated here (the same errors, exit 2, nothing sent), then
    by the service, which runs it on its own bus and tracker under its data directory."""
    if args.out is not None or args.resume is not None:
        raise InputError(
            "--out and --resume are not for --daemon: the service keeps campaigns under its data directory"
        )
    if args.live is not None or args.live_assets is not None:
        raise InputError(
            "--live and --live-assets are not for --daemon: the service's own live view (`live:` "
            "in its config) shows the campaigns it runs"
        )
    plan = load_plan(args.plan)
    doc = read_yaml(args.plan) or {}
    if plan.poses.file:  # resolved against the plan's folder, as load_plan does
        doc["poses"]["file"] = plan.poses.file
    robot = args.robot or plan.robot
    with ServiceClient(robot, args.connect, args.zenoh_config) as client:
        client.follow()  # before the start: no progress message is missed
        reply = client.control("start", yaml.safe_dump(doc, sort_keys=False))
        if not reply.get("ok"):
            print(f"katanad run-campaign: {reply.get('error')}", file=sys.stderr)
            return int(reply.get("exit_code", EXIT_FAULT))
        campaign_id = reply["campaign_id"]
        print(f"campaign {campaign_id} started on the {robot} service", flush=True)
        for note in reply.get("notes", []):
            print(f"  {note}", flush=True)
        terminal = _Terminal()

        def show(topic: str, payload: dict[str, Any]) -> None:
            if topic.endswith("/events"):
                where = (
                    "" if payload.get("pose_index") is None else f" (pose {payload['pose_index']})"
                )
                print(f"{payload.get('kind')}: {payload.get('message')}{where}", flush=True)
            else:
                terminal(payload)

        try:
            last = follow_campaign(client, campaign_id, show)
        except KeyboardInterrupt:
            print(
                f"\nkatanad run-campaign: stopped following; campaign {campaign_id} goes on in "
                f"the service (katanad abort --robot {robot} stops it)",
                file=sys.stderr,
            )
            return EXIT_FAULT
    status = last.get("status", "ended")
    print(
        f"campaign {campaign_id}: {status}, {last.get('poses_measured')}/{last.get('poses_planned')} "
        f"poses; written to the arm: {'yes' if last.get('written') else 'no'}; "
        f"directory: {last.get('directory')}"
    )
    if status == "done":
        return EXIT_OK
    print(f"katanad run-campaign: {status}: {last.get('message')}", file=sys.stderr)
    return EXIT_FAULT
