"""Issue 27, item 13, through the real CLI with the in-process emulator: a directory resumed as
the other kind (a calibration campaign, an ISO 9283 test) is refused naming what it is and the
command that resumes it; an ISO 9283 resume refuses a --cycles or --plane the test did not
start with; a refused start leaves no campaign directory of its own behind; a write-back
removes the temporary files katanad processes no longer alive left, and only those; a mixed
model found as a campaign starts is in its report; `katanad export` says which channels of
another program it skipped."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import yaml
from campaign_plans import TOOL_DEFINITIONS, TRUTH
from cli import run_katanad
from mcap.writer import Writer

from katanad.arm.kni_store import KniStore, default_model_path
from katanad.campaign.lock import RobotLock
from katanad.kinematics.model import PAPER_TABLE2, parameters_from_mapping
from katanad.protocols.katana450 import KNI_CONFIG
from katanad.recording.reader import read_recording


def _plan_file(folder: Path, robot: str, **sections: dict[str, Any]) -> Path:
    """A 20-pose dry-run campaign on the in-process emulator, no verification, no arm check
    (neither is under test here), campaigns kept under ``folder/out``."""
    doc: dict[str, Any] = {
        "robot": robot,
        "bus": {"kind": "emulator", "truth": TRUTH, "speed": 0, "heartbeat_ms": 250},
        "tracker": {"tool_definitions": TOOL_DEFINITIONS},
        "poses": {"count": 20, "seed": 4},
        "motion": {"settle_s": 0},
        "sampling": {"frames": 10, "min_frames": 8},
        "write_back": {"mode": "dry-run"},
        "verification": {"enabled": False, "iso9283_cycles": 2},
        "check": {"enabled": False},
        "zenoh": {"enabled": False},
        "output": {"directory": str(folder / "out")},
    }
    for name, values in sections.items():
        doc[name] = doc.get(name, {}) | values
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{robot}.yaml"
    path.write_text(yaml.safe_dump(doc), encoding="utf-8")
    return path


def _done(*args: str) -> subprocess.CompletedProcess[str]:
    done = run_katanad(*args)
    assert done.returncode == 0, done.stdout + done.stderr
    return done


@pytest.fixture(scope="module")
def finished(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A finished calibration campaign and a finished ISO 9283 test (2 cycles), and their plan."""
    folder = tmp_path_factory.mktemp("finished")
    plan = _plan_file(folder, "katana-minor-finished")
    _done("run-campaign", str(plan), "--out", str(folder / "campaign"))
    _done("iso9283", str(plan), "--out", str(folder / "iso"))
    return {"plan": plan, "campaign": folder / "campaign", "iso": folder / "iso"}


def _refused(*args: str) -> str:
    """stderr of a command that must be refused as bad input: exit 2, one line, no traceback."""
    refused = run_katanad(*args)
    assert refused.returncode == 2, refused.stdout + refused.stderr
    assert "already done" not in refused.stdout and "Traceback" not in refused.stderr
    assert len(refused.stderr.splitlines()) == 1, refused.stderr
    return refused.stderr


def test_each_kind_of_directory_refuses_to_be_resumed_as_the_other(
    finished: dict[str, Path],
) -> None:
    plan, campaign, iso = (str(finished[k]) for k in ("plan", "campaign", "iso"))
    segments = sorted(Path(campaign).glob("*.mcap")) + sorted(Path(iso).glob("*.mcap"))
    said = _refused("iso9283", plan, "--resume", campaign)
    assert (
        f"{campaign}: a calibration campaign, not an ISO 9283 test; resume it with: "
        f"katanad run-campaign {campaign}/plan.yaml --resume {campaign}"
    ) in said, said
    said = _refused("run-campaign", plan, "--resume", iso)
    assert (
        f"{iso}: an ISO 9283 test, not a calibration campaign; resume it with: "
        f"katanad iso9283 {iso}/plan.yaml --resume {iso}"
    ) in said, said
    assert sorted(Path(campaign).glob("*.mcap")) + sorted(Path(iso).glob("*.mcap")) == segments


def test_an_iso9283_resume_refuses_cycles_or_a_plane_the_test_did_not_start_with(
    finished: dict[str, Path],
) -> None:
    plan, iso = str(finished["plan"]), str(finished["iso"])
    said = _refused("iso9283", plan, "--resume", iso, "--cycles", "5")
    assert f"--cycles 5: the test in {iso} was started with --cycles 2" in said, said
    said = _refused("iso9283", plan, "--resume", iso, "--plane", "C3-C4-C5-C6")
    assert f"--plane C3-C4-C5-C6: the test in {iso} was started with --plane C1-C2-C7-C8" in said
    # What it started with is no change: the finished test is simply done.
    same = _done("iso9283", plan, "--resume", iso, "--cycles", "2", "--plane", "C1-C2-C7-C8")
    assert "already done" in same.stdout


def test_a_refused_start_leaves_no_campaign_directory_of_its_own(tmp_path: Path) -> None:
    plan = _plan_file(tmp_path, "katana-minor-locked")
    mine = tmp_path / "mine"  # the user's directory, made before: never removed
    mine.mkdir()
    (mine / "notes.txt").write_text("the user's\n", encoding="utf-8")
    with RobotLock("katana-minor-locked"):  # another katanad drives this robot
        for out in ([], ["--out", str(tmp_path / "new" / "campaign")], ["--out", str(mine)]):
            refused = run_katanad("run-campaign", str(plan), *out)
            assert refused.returncode == 1, refused.stdout + refused.stderr
            assert "is in use by katanad pid" in refused.stderr
    assert list((tmp_path / "out").glob("*")) == []
    assert not (tmp_path / "new" / "campaign").exists()
    assert sorted(p.name for p in mine.iterdir()) == ["notes.txt"]


def test_a_directory_holding_another_plan_is_refused_and_its_plan_kept(tmp_path: Path) -> None:
    """Noticed at issue 27's close: ``--out DIR`` where DIR held a ``plan.yaml`` and no recording
    ran the new plan but kept the old file, the one a ``--resume`` runs."""
    directory = tmp_path / "campaign"
    directory.mkdir()
    theirs = yaml.safe_dump({"robot": "katana-minor-other", "poses": {"count": 30}})
    (directory / "plan.yaml").write_text(theirs, encoding="utf-8")
    plan = _plan_file(tmp_path, "katana-minor-plan")
    refused = run_katanad("run-campaign", str(plan), "--out", str(directory))
    assert refused.returncode == 2, refused.stdout + refused.stderr
    assert f"{directory / 'plan.yaml'}: another plan than this campaign's" in refused.stderr
    assert "Traceback" not in refused.stderr
    assert (directory / "plan.yaml").read_text(encoding="utf-8") == theirs  # not overwritten
    assert sorted(p.name for p in directory.iterdir()) == ["plan.yaml"]  # nothing recorded


def _kni_lab(folder: Path) -> Path:
    """A fresh copy of the stock KNI configuration in ``folder``; its path."""
    folder.mkdir(parents=True)
    config = folder / "katana450.cfg"
    shutil.copyfile(KNI_CONFIG, config)
    return config


def _dead_pid() -> int:
    """The pid of a process that has ended (and been reaped)."""
    ended = subprocess.Popen([sys.executable, "-c", "pass"])
    ended.wait()
    return ended.pid


def test_a_write_back_removes_the_temporary_files_of_dead_katanad_processes_only(
    tmp_path: Path,
) -> None:
    config = _kni_lab(tmp_path / "lab")
    dead, alive = _dead_pid(), os.getpid()
    model = default_model_path(config).name
    stale = [
        f".katana450.cfg.{dead}.tmp",  # a write killed before its renames
        f".{model}.{dead}.tmp",
        f".katana450.cfg.bak.{dead}.tmp",
        f".katana450.cfg.katanad-probe.{dead}.tmp",  # a start's try of the directory, killed
        f".katana450.cfg.katanad-probe.{dead}.tmp.renamed",
    ]
    kept = [
        f".katana450.cfg.{alive}.tmp",  # a process still alive may still be writing it
        f".notes.txt.{dead}.tmp",  # not a file katanad writes
        f"katana450.cfg.{dead}.tmp",
        f".katana450.cfg.{dead}.tmp.old",
    ]
    for name in stale + kept:
        (config.parent / name).write_bytes(b"left behind\n")
    plan = _plan_file(
        tmp_path,
        "katana-minor-leftovers",
        bus={"emulate": "kni", "config": str(config)},
        write_back={"mode": "apply"},
    )
    done = _done("run-campaign", str(plan), "--out", str(tmp_path / "campaign"))
    assert "written to the arm: yes" in done.stdout
    left = {p.name for p in config.parent.iterdir()}
    assert left == {config.name, f"{config.name}.bak", model, *kept}, left


def test_a_mixed_model_found_as_the_campaign_starts_is_in_its_report(tmp_path: Path) -> None:
    config = _kni_lab(tmp_path / "lab")
    KniStore(config).write(parameters_from_mapping(PAPER_TABLE2), 7)
    # The configuration back as it was: what a write-back cut between its two renames leaves.
    shutil.copyfile(config.with_name(config.name + ".bak"), config)
    plan = _plan_file(tmp_path, "katana-minor-mixed", bus={"emulate": "kni", "config": str(config)})
    _done("run-campaign", str(plan), "--out", str(tmp_path / "campaign"))
    recording = read_recording(*sorted((tmp_path / "campaign").glob("campaign-*.mcap")))
    assert "mixed-model" in [e["kind"] for e in recording.topic("/campaign/events")]
    report = (tmp_path / "campaign" / "report.md").read_text(encoding="utf-8")
    assert "**The arm held a mixed parameter set** as a run began: " in report, report
    assert "cut between its two renames" in report, report


def test_export_says_which_channels_of_another_program_it_skipped(
    finished: dict[str, Path], tmp_path: Path
) -> None:
    directory = tmp_path / "campaign"
    shutil.copytree(finished["campaign"], directory)
    with (directory / "camera.mcap").open("wb") as handle:  # another program's, beside it
        writer = Writer(handle)
        writer.start()
        camera = writer.register_channel("/camera/image", "cdr", 0)
        for i in range(3):
            writer.add_message(camera, i, b"\x00\xff not katanad's", i, i)
        writer.finish()
    done = _done("export", str(directory), "--csv", str(tmp_path / "poses.csv"))
    assert "20 poses written" in done.stdout
    assert "katanad: /camera/image: 3 messages skipped (not a katanad channel)" in done.stderr, (
        done.stderr
    )
