"""Issue 27, defect 7: a campaign that has calibrated leaves ``report.md`` and ``result.json``
whatever ends it afterwards, and its closing message tells where they are.

Each case runs the real CLI against a `katanad emulate` process and cuts the campaign short
after its calibration: SIGTERM while the write-back is on the wire (sent by the loopback
forwarder of the bus, tests/tcp_cut.py, as the first model request passes), the markers hidden
once verification starts (every target then fails to be measured: verification fails), and the
tracker gone once verification starts (tests/marker_link.py; a target verification cannot
measure fails it, whatever the reason)."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from cli import run_katanad
from emulator_process import EmulatorProcess, emulator_process
from marker_link import MarkerLink
from model_write import at_model_request, socketcand_plan
from tcp_cut import CuttableLink

from katanad.recording.reader import read_recording


@pytest.fixture
def emu(tmp_path: Path) -> Iterator[EmulatorProcess]:
    with emulator_process(tmp_path / "arm") as process:
        yield process


def _plan(path: Path, can_port: int, tracker: dict[str, Any], write_back: str) -> Path:
    """A 20-pose campaign (the arm check off: it has its own tests) on the bus at ``can_port``."""
    return socketcand_plan(
        path,
        can_port,
        f"katana-closing-{path.stem}",
        tracker=tracker,
        poses={"count": 20, "seed": 4},
        motion={"settle_s": 0},
        # No re-measurement (a verification target that cannot be measured fails at once), and
        # room for outliers, so no acquisition pose needs one.
        sampling={"frames": 10, "min_frames": 5, "retries": 0},
        write_back={"mode": write_back},
        verification={"count": 4},
        check={"enabled": False},
    )


def _start(plan: Path, directory: Path) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "katanad", "run-campaign", str(plan), "--out", str(directory)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip


def _at_verification(proc: subprocess.Popen[str]) -> list[str]:
    """The CLI's output up to its "verifying" progress line (printed as the phase starts)."""
    assert proc.stdout is not None
    seen = []
    for line in proc.stdout:
        seen.append(line)
        if "  verifying  " in line:
            return seen
    raise AssertionError("verification never started:\n" + "".join(seen))


def _assert_reported(directory: Path, stdout: str, written: str, ended: str) -> str:
    """The closing line names the report, which with result.json says how the campaign ended;
    the campaign stays resumable (no ``finished`` event). Returns the report."""
    assert f"written to the arm: {written}; report: {directory / 'report.md'}\n" in stdout, stdout
    assert "ended before calibrating" not in stdout
    report = (directory / "report.md").read_text(encoding="utf-8")
    assert f"**Ended {ended} after calibrating**" in report, report
    assert "--resume ." in report and "[lm] identified parameters" in report
    result = json.loads((directory / "result.json").read_text(encoding="utf-8"))
    assert result["campaign"]["ended"]["status"] == ended
    assert "verification" not in result  # verification never completed
    recording = read_recording(*sorted(directory.glob("campaign-*.mcap")))
    assert "finished" not in [e["kind"] for e in recording.topic("/campaign/events")]
    assert "## Verification" not in report
    # The plots are drawn even so: SVG takes milliseconds, inside the 2 s a stop is answered in.
    assert "[`errors.svg`](errors.svg)" in report and (directory / "errors.svg").is_file()
    return report


def test_sigterm_during_the_write_back_still_leaves_the_report_and_resume_verifies(
    emu: EmulatorProcess, tmp_path: Path
) -> None:
    directory = tmp_path / "campaign"
    tracker = emu.hardware()["tracker"]
    with CuttableLink(emu.can_port) as link:
        plan = _plan(tmp_path / "sigterm.yaml", link.port, tracker, "apply")
        proc = _start(plan, directory)
        try:
            link.act_at(at_model_request(1, after=True), lambda: proc.send_signal(signal.SIGTERM))
            stdout, stderr = proc.communicate(timeout=300)
        finally:
            proc.kill()
        assert proc.returncode == 0, stdout + stderr  # a stop on request: exit 0, resumable
        assert "campaign campaign: interrupted, " in stdout and "Traceback" not in stderr, stdout
        report = _assert_reported(directory, stdout, "yes", "interrupted")
        assert "Write-back: apply, written." in report
        assert json.loads((directory / "result.json").read_text())["campaign"]["written"]

        resumed = run_katanad("run-campaign", str(plan), "--resume", str(directory), timeout=300)
    assert resumed.returncode == 0, resumed.stdout + resumed.stderr
    assert "written to the arm: yes" in resumed.stdout
    result = json.loads((directory / "result.json").read_text(encoding="utf-8"))
    assert "ended" not in result["campaign"] and set(result["verification"]) == {"new", "old"}
    assert "**Ended" not in (directory / "report.md").read_text(encoding="utf-8")
    assert (directory / "errors.svg").is_file()


@pytest.mark.parametrize(
    ("cut", "why"),
    [("markers-hidden", "10 invalid"), ("tracker-gone", "unreachable")],
    ids=["markers-hidden", "tracker-gone"],
)
def test_a_verification_that_fails_still_leaves_the_report(
    emu: EmulatorProcess, tmp_path: Path, cut: str, why: str
) -> None:
    directory = tmp_path / "campaign"
    with MarkerLink(emu.tracker_port) as markers:
        tracker = {"protocol": "jsonl", "host": "127.0.0.1", "port": markers.port}
        plan = _plan(tmp_path / f"{cut}.yaml", emu.can_port, tracker, "dry-run")
        proc = _start(plan, directory)
        try:
            seen = _at_verification(proc)
            if cut == "markers-hidden":
                markers.occlude()
            else:
                markers.close()
            stdout, stderr = proc.communicate(timeout=300)
        finally:
            proc.kill()
    stdout = "".join(seen) + stdout
    assert proc.returncode == 1, stdout + stderr
    assert "campaign campaign: failed, " in stdout and "Traceback" not in stderr, stdout
    assert "failed: verification: a target could not be measured" in stderr, stderr
    assert why in stderr, stderr
    report = _assert_reported(directory, stdout, "no", "failed")
    # The write-back's own line is not the ending's: a dry run was simply not written.
    assert "Write-back: dry-run, not written." in report, report
