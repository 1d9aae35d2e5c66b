"""Every stop within 2 s: a stop request (what SIGTERM, Ctrl-C and ``katanad abort`` send) in
each phase of a campaign halts the arm and ends the run, and the campaign stays resumable.

In-process runs take the request at a precise moment (a progress callback, a tracker frame, the
start of the write-back); the CLI runs send real signals to a real ``katanad run-campaign``.
"""

from __future__ import annotations

import dataclasses
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from campaign_plans import TRUTH, small_plan
from cli import run_python
from stock_arm import AT_THE_STOPS

from katanad.campaign.hardware import Hardware, connect, start_emulators
from katanad.campaign.outcome import Outcome
from katanad.campaign.runner import Campaign
from katanad.drivers.tracker import FrameSource, TrackerFrame
from katanad.plan import Plan
from katanad.recording.reader import read_recording
from katanad.telemetry import CampaignTelemetry

STOP_BOUND_S = 2.0  # the bound: request to run() returned, the arm holding
#: Model angles of the mechanical stops homing drives to (protocols/katana450/README.md): an arm
#: switched on there is homed at once, so a slow emulator spends its time in the first move.


def truth_file(tmp_path: Path, power_on_q_deg: list[float] | None = None) -> str:
    """The Table 2 truth, standing at ``power_on_q_deg`` when switched on (homing travels)."""
    doc = yaml.safe_load(Path(TRUTH).read_text(encoding="utf-8"))
    if power_on_q_deg is not None:
        doc["power_on_q_deg"] = power_on_q_deg
    path = tmp_path / "truth.yaml"
    path.write_text(yaml.safe_dump(doc), encoding="utf-8")
    return str(path)


class StopOnFrame:
    """A tracker that asks the campaign to stop at its ``n``-th frame once ``armed``, and counts
    the frames asked of it after that (``after_stop``): sampling that ends between frames asks
    for none."""

    def __init__(self, source: FrameSource, n: int) -> None:
        self.source = source
        self.n = n
        self.armed = threading.Event()
        self.campaign: Campaign | None = None
        self.requested_at: float | None = None
        self.after_stop = 0
        self._frames = 0

    def next_frame(self, timeout_s: float) -> TrackerFrame:
        if self.requested_at is not None:
            self.after_stop += 1
        frame = self.source.next_frame(timeout_s)
        if self.armed.is_set() and self.requested_at is None:
            self._frames += 1
            if self._frames == self.n and self.campaign is not None:
                self.requested_at = time.monotonic()
                self.campaign.request_stop()
        return frame

    def discard_pending(self) -> None:
        self.source.discard_pending()


class Observed(CampaignTelemetry):
    """No Zenoh session: every event and progress payload goes to ``observe`` instead."""

    def __init__(self, robot: str) -> None:
        super().__init__(None, robot)
        self.observe: Callable[[dict[str, Any]], None] = lambda _: None

    def publish(self, suffix: str, payload: Mapping[str, Any]) -> None:
        self.observe(dict(payload))


@dataclasses.dataclass
class Stopped:
    outcome: Outcome
    latency_s: float
    drive_states: dict[int, str]
    moving: bool  # whether any joint still moved after run() returned
    frames_after_stop: int  # tracker frames asked for after a ``frame=`` stop request


def joints_moving(hw: Hardware) -> bool:
    first = hw.arm.read_positions().counts
    time.sleep(0.2)
    return bool(np.any(np.abs(hw.arm.read_positions().counts - first) > 2))


def run_and_stop(
    plan: Plan,
    directory: Path,
    when: Callable[[dict[str, Any]], bool] | None = None,
    delay_s: float = 0.0,
    frame: int | None = None,
    during_write_back: bool = False,
) -> Stopped:
    """Run ``plan``; ask for a stop ``delay_s`` after the first progress/event payload for which
    ``when`` holds (or at the ``frame``-th tracker frame after it, or as the write-back starts)."""
    requested: list[float] = []
    with start_emulators(plan) as emulators, connect(plan, emulators) as hw:
        tracker = StopOnFrame(hw.tracker, frame or 0)
        campaign = Campaign(
            plan,
            directory,
            telemetry=Observed(plan.robot),
            progress=lambda p: observe(p),
            echo=lambda _: None,
        )
        tracker.campaign = campaign

        def request() -> None:
            requested.append(time.monotonic())
            campaign.request_stop()

        def observe(payload: dict[str, Any]) -> None:
            if when is None or requested or tracker.armed.is_set() or not when(payload):
                return
            if frame is not None:
                tracker.armed.set()
            elif delay_s:
                threading.Timer(delay_s, request).start()
            else:
                request()

        assert isinstance(campaign.telemetry, Observed)
        campaign.telemetry.observe = observe
        if during_write_back:
            write_model = hw.arm.write_model

            def stop_then_write(*args: Any, **kwargs: Any) -> Any:
                request()  # the signal arrives as the first SDO goes out
                return write_model(*args, **kwargs)

            hw.arm.write_model = stop_then_write  # type: ignore[method-assign]
        outcome = campaign.run(dataclasses.replace(hw, tracker=tracker))
        ended = time.monotonic()
        if tracker.requested_at is not None:
            requested.append(tracker.requested_at)
        assert requested, "the stop was never requested: the phase was not reached"
        states = {joint: drive.state for joint, drive in emulators.arm.drives.items()}
        moving = joints_moving(hw)
    return Stopped(outcome, ended - requested[0], states, moving, tracker.after_stop)


def events(directory: Path) -> list[str]:
    recording = read_recording(*sorted(directory.glob("campaign-*.mcap")))
    return [e["kind"] for e in recording.topic("/campaign/events")]


def assert_stopped_and_holding(stopped: Stopped) -> None:
    assert stopped.outcome.status == "interrupted", stopped.outcome.message
    assert "stopped on request" in stopped.outcome.message
    assert stopped.latency_s < STOP_BOUND_S, f"took {stopped.latency_s:.2f} s"
    assert not stopped.moving
    assert set(stopped.drive_states.values()) <= {"quick_stop", "operation_enabled"}


def test_stop_during_homing_halts_within_2_s(tmp_path: Path) -> None:
    truth = truth_file(tmp_path, [60.0, 60.0, -60.0, 60.0, 60.0])
    plan = small_plan(bus={"truth": truth, "speed": 0.05})
    stopped = run_and_stop(plan, tmp_path / "c", lambda p: p.get("kind") == "homing", 0.5)
    assert_stopped_and_holding(stopped)
    assert "quick_stop" in stopped.drive_states.values()  # it was moving: it braked
    assert stopped.outcome.poses_measured == 0


def test_stop_during_a_long_move_halts_within_2_s_and_resume_completes(tmp_path: Path) -> None:
    # The arm check off (tests/test_check.py): the long move stopped is the one to the first pose.
    slow = small_plan(
        bus={"speed": 0.05, "truth": truth_file(tmp_path, AT_THE_STOPS.tolist())},
        check={"enabled": False},
    )
    stopped = run_and_stop(slow, tmp_path / "c", lambda p: p.get("kind") == "started", 0.5)
    assert_stopped_and_holding(stopped)
    assert set(stopped.drive_states.values()) == {"quick_stop"}  # braked mid-move, all five
    assert events(tmp_path / "c")[-1] == "interrupted"
    # Resumable: the same directory, at full speed, ends done with every pose.
    campaign = Campaign.resume(tmp_path / "c", echo=lambda _: None)
    campaign.plan = replace(campaign.plan, bus=replace(campaign.plan.bus, speed=0))
    outcome = campaign.run()
    assert outcome.status == "done" and outcome.poses_measured == 40


@pytest.mark.parametrize("check", [True, False], ids=["in-the-check", "at-the-first-pose"])
def test_stop_while_settling_ends_at_once(tmp_path: Path, check: bool) -> None:
    # The arm check (issue 25) settles at its first stop; without it the first pose settles.
    plan = small_plan(motion={"settle_s": 30.0}, check={"enabled": check})
    stopped = run_and_stop(plan, tmp_path / "c", lambda p: p.get("kind") == "started", 0.5)
    assert_stopped_and_holding(stopped)
    assert stopped.outcome.poses_measured == 0


def test_stop_while_sampling_ends_between_frames(tmp_path: Path) -> None:
    # 1000 frames a pose, stopped at the 50th of the third: a sample that ran to its end would
    # ask the tracker for 950 more. The arm check off: its sampling is not the one under test.
    plan = small_plan(sampling={"frames": 1000, "min_frames": 800}, check={"enabled": False})
    stopped = run_and_stop(
        plan, tmp_path / "c", lambda p: p.get("phase") == "acquiring" and p["pose"] == 2, frame=50
    )
    assert_stopped_and_holding(stopped)
    assert stopped.frames_after_stop == 0  # not one frame more once asked to stop
    assert stopped.outcome.poses_measured == 2  # the cut pose is measured again on resume


def test_stop_during_calibration_writes_nothing_and_stays_resumable(tmp_path: Path) -> None:
    plan = small_plan(check={"enabled": False})  # the arm check has its own tests
    stopped = run_and_stop(plan, tmp_path / "c", lambda p: p.get("phase") == "calibrating")
    assert_stopped_and_holding(stopped)
    assert not stopped.outcome.written
    assert "written" not in events(tmp_path / "c")


def test_stop_during_write_back_finishes_it_and_resume_does_not_write_again(
    tmp_path: Path,
) -> None:
    plan = small_plan(check={"enabled": False})  # the arm check has its own tests
    stopped = run_and_stop(plan, tmp_path / "c", during_write_back=True)
    assert_stopped_and_holding(stopped)
    recording = read_recording(*sorted((tmp_path / "c").glob("campaign-*.mcap")))
    writes = [m for m in recording.topic("/arm/parameters") if m["action"] == "write"]
    assert len(writes) == 1  # finished, not cut half-way
    assert "verified" not in events(tmp_path / "c")
    outcome = Campaign.resume(tmp_path / "c", echo=lambda _: None).run()
    assert outcome.status == "done" and outcome.written and outcome.verification is not None
    recording = read_recording(*sorted((tmp_path / "c").glob("campaign-*.mcap")))
    assert [m["action"] for m in recording.topic("/arm/parameters")].count("write") == 1
    result = yaml.safe_load((tmp_path / "c" / "result.json").read_text(encoding="utf-8"))
    before = yaml.safe_load((tmp_path / "c" / "params-before.yaml").read_text(encoding="utf-8"))
    # "before" is what the arm held when the campaign began, not what its first run wrote.
    assert result["campaign"]["parameters_before"]["a2"] == pytest.approx(
        before["parameters"]["a2"]
    )


def test_stop_during_verification_sampling_ends_within_2_s(tmp_path: Path) -> None:
    plan = small_plan(verification={"count": 30}, check={"enabled": False})
    stopped = run_and_stop(plan, tmp_path / "c", lambda p: p.get("phase") == "verifying", frame=25)
    assert_stopped_and_holding(stopped)
    assert stopped.frames_after_stop == 0  # the pose's sample ended between frames
    assert stopped.outcome.written  # the write-back before it is whole
    assert "verified" not in events(tmp_path / "c")


def test_resume_of_a_finished_campaign_changes_nothing(tmp_path: Path) -> None:
    directory = tmp_path / "c"
    plan = small_plan(verification={"enabled": False}, check={"enabled": False})
    assert Campaign(plan, directory, echo=lambda _: None).run().status == "done"
    plan_file = tmp_path / "plan.yaml"
    plan_file.write_text(yaml.safe_dump(plan.document()), encoding="utf-8")
    before = {p.name: (p.stat().st_mtime_ns, p.read_bytes()) for p in directory.iterdir()}
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "katanad",
            "run-campaign",
            str(plan_file),
            "--resume",
            str(directory),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    assert "already done" in done.stdout and "Traceback" not in done.stderr
    after = {p.name: (p.stat().st_mtime_ns, p.read_bytes()) for p in directory.iterdir()}
    assert after == before  # no new segment, report.md and result.json untouched


# -- real signals to a real CLI ---------------------------------------------------------------


@pytest.fixture
def slow_plan_file(tmp_path: Path) -> Path:
    plan = small_plan(
        bus={"speed": 0.05, "truth": truth_file(tmp_path, AT_THE_STOPS.tolist())},
        output={"directory": str(tmp_path / "out")},
    )
    path = tmp_path / "plan.yaml"
    path.write_text(yaml.safe_dump(plan.document()), encoding="utf-8")
    return path


def start_campaign(plan_file: Path, directory: Path) -> subprocess.Popen[str]:
    """``katanad run-campaign PLAN --out DIR`` as its own process (this run's lock directory)."""
    return subprocess.Popen(
        [sys.executable, "-m", "katanad", "run-campaign", str(plan_file), "--out", str(directory)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_signal_mid_move_ends_the_process_within_2_s(
    tmp_path: Path, slow_plan_file: Path, signum: int
) -> None:
    directory = tmp_path / "c"
    proc = start_campaign(slow_plan_file, directory)
    try:
        deadline = time.monotonic() + 60
        while not any(directory.glob("campaign-*.mcap")) and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(1.0)  # booted, homed (at once: at the stops), well inside the first move
        sent = time.monotonic()
        proc.send_signal(signum)
        out, err = proc.communicate(timeout=30)
        took = time.monotonic() - sent
    finally:
        proc.kill()
    assert took < STOP_BOUND_S, f"exited {took:.2f} s after the signal"
    assert proc.returncode == 0, err
    assert "interrupted" in out and "--resume" in err and "Traceback" not in err
    assert events(directory)[-1] == "interrupted"


def test_ctrl_c_in_the_first_half_second_prints_no_traceback(
    slow_plan_file: Path, tmp_path: Path
) -> None:
    for n, delay in enumerate((0.1, 0.2, 0.3, 0.4, 0.5)):
        proc = start_campaign(slow_plan_file, tmp_path / f"c{n}")
        time.sleep(delay)
        proc.send_signal(signal.SIGINT)
        try:
            _, err = proc.communicate(timeout=30)
        finally:
            proc.kill()
        # The interpreter's own start-up (site, before any katanad code can run) is out of our
        # reach on a loaded machine; from the first line of katanad on, no traceback at all.
        assert not re.search(r'File "[^"]*/katanad/', err), f"Ctrl-C after {delay} s:\n{err}"
        if "Traceback" in err:
            assert "KeyboardInterrupt" in err and "<frozen" in err, err


#: The main thread pausing (a settle time) while a signal's handler sets the stop request, as
#: ``run-campaign`` and ``check`` do: 300 times, the signal landing at a random moment of a
#: loop of zero-length pauses, which spends most of its time inside the pause.
_SIGNAL_IN_A_PAUSE = """
import random, signal, threading
from katanad.campaign.stop import StopRequested, pause
rng = random.Random(5)
for _ in range(300):
    stop = threading.Event()
    signal.signal(signal.SIGALRM, lambda *_: stop.set())
    signal.setitimer(signal.ITIMER_REAL, rng.uniform(0.0005, 0.003))
    try:
        while True:
            pause(stop, 0.0)
    except StopRequested:
        pass
print("every stop acted on", flush=True)
"""


def test_a_stop_signal_landing_inside_a_pause_is_acted_on_never_hangs() -> None:
    """The handler runs on the main thread wherever it is. ``pause`` used to wait on the
    Event, so a handler landing while it held the Event's lock (not reentrant) waited for it
    forever: the campaign hung, Ctrl-C and SIGTERM alike (seen once in a suite run, the test
    above timing out with the campaign moving on). This script hung within its first trials."""
    done = run_python(_SIGNAL_IN_A_PAUSE, timeout=30)
    assert done.returncode == 0, done.stderr
    assert done.stdout == "every stop acted on\n"
