"""A stock Katana 450 controller, as a lab would drive it: `katanad emulate --kni-port` in one
process, the `katanad` CLI in others, over KNI on loopback TCP. A campaign writes the model into
the arm's KNI configuration and katanad's model file and verifies it read back over KNI; a
118-pose campaign killed with SIGKILL resumes; `params read/write/restore` work over KNI."""

from __future__ import annotations

import re
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from campaign_plans import TOOL_DEFINITIONS, small_plan
from cli import kill_campaign_after, run_katanad
from emulator_process import EmulatorProcess, emulator_process

from katanad.arm.kni_store import KniStore
from katanad.campaign.runner import Campaign
from katanad.drivers.kni.config_file import parse_config
from katanad.kinematics.model import INDEX, PARAMETER_NAMES
from katanad.protocols.katana450 import KNI_CONFIG
from katanad.recording.reader import read_recording


@pytest.fixture(scope="module")
def emulator(tmp_path_factory: pytest.TempPathFactory) -> Iterator[EmulatorProcess]:
    with emulator_process(tmp_path_factory.mktemp("kni-arm"), kni=True) as process:
        yield process


def _plan(emulator: EmulatorProcess, folder: Path, **overrides: dict[str, Any]) -> Path:
    """A plan for the emulated controller, with the arm's own copy of the stock configuration
    in ``folder`` (the plan names it relative to itself, as a lab's plan would)."""
    folder.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(KNI_CONFIG, folder / "katana450.cfg")
    doc: dict[str, Any] = {
        "robot": "katana-kni",
        "bus": {"kind": "kni", "host": "127.0.0.1", "port": emulator.kni_port,
                "config": "katana450.cfg"},
        "tracker": {"protocol": "ndi", "host": "127.0.0.1", "port": emulator.tracker_port, "tool_definitions": TOOL_DEFINITIONS},
        "poses": {"count": 118, "seed": 11},
        "motion": {"settle_s": 0},
        "sampling": {"frames": 10, "min_frames": 8},
        "write_back": {"mode": "apply"},
        "verification": {"count": 20, "seed": 77},
        "check": {},
        "zenoh": {"enabled": False},
    }  # fmt: skip
    for section, values in overrides.items():
        doc[section].update(values)
    path = folder / "plan.yaml"
    path.write_text(yaml.safe_dump(doc), encoding="utf-8")
    return path


def _changed_lines(old: bytes, new: bytes) -> list[bytes]:
    pairs = list(zip(old.split(b"\n"), new.split(b"\n"), strict=True))
    return [a for a, b in pairs if a != b]


def test_a_campaign_over_kni_writes_the_model_where_kni_and_katanad_read_it(
    emulator: EmulatorProcess, tmp_path: Path
) -> None:
    # 40 poses: what is written where over KNI does not depend on how many (the figures below
    # hold with margins of 3 and 2: held out 0.019 of 0.61 mm, verified 0.079 of 0.62 mm). The
    # arm check off: tests/test_check.py runs it over KNI; it measures nothing written here.
    plan = _plan(
        emulator, tmp_path / "lab", poses={"count": 40, "seed": 4}, check={"enabled": False}
    )
    config = tmp_path / "lab" / "katana450.cfg"
    directory = tmp_path / "campaign"
    done = run_katanad("run-campaign", str(plan), "--out", str(directory), timeout=300)
    assert done.returncode == 0, done.stdout + done.stderr
    recording = read_recording(*sorted(directory.glob("campaign-*.mcap")))
    assert len(recording.poses) == 40
    result = recording.topic("/calibration/result")[-1]
    assert result["validation"]["after"]["dp"] < 0.1 * result["validation"]["before"]["dp"]
    calibrated = np.array([result["parameters"][n] for n in PARAMETER_NAMES])

    # The configuration changed in its joints' angleOffset and segment1..3 only, and KNI reads
    # the calibrated zeros and lengths from it.
    stock = KNI_CONFIG.read_bytes()
    changed = _changed_lines(stock, config.read_bytes())
    assert changed and all(line.startswith((b"angleOffset", b"segment")) for line in changed)
    kni = parse_config(config.read_bytes(), str(config))
    assert kni.segments_mm[:3] == pytest.approx(
        [calibrated[INDEX[n]] for n in ("a2", "a3", "d5")], abs=1e-9
    )
    # The model file holds all 23 exactly, and the two files agree.
    held = KniStore(config).read()
    assert np.array_equal(held.params, calibrated) and held.disagreement is None

    # Verification ran after write-back with the model read back over KNI.
    verified = recording.topic("/campaign/verification")
    new = np.mean([v["error_mm"] for v in verified if v["model"] == "new"])
    old = np.mean([v["error_mm"] for v in verified if v["model"] == "old"])
    assert new < 0.3 * old
    report = (directory / "report.md").read_text(encoding="utf-8")
    assert "configuration only (KNI's kinematics)" in report

    # A new connection reads the same model back.
    read = run_katanad("params", "read", "--plan", str(plan), "--out", str(tmp_path / "r.yaml"))
    assert read.returncode == 0, read.stderr
    again = yaml.safe_load((tmp_path / "r.yaml").read_text(encoding="utf-8"))["parameters"]
    # (a parameter file keeps 9 decimals)
    assert [again[n] for n in PARAMETER_NAMES] == pytest.approx(calibrated.tolist(), abs=1e-9)


def test_a_killed_campaign_over_kni_resumes(emulator: EmulatorProcess, tmp_path: Path) -> None:
    plan = _plan(
        emulator,
        tmp_path / "lab",
        write_back={"mode": "dry-run"},
        verification={"enabled": False},
        check={"enabled": False},  # before each run's poses; not under test (test_check.py)
    )
    directory = tmp_path / "killed"
    kill_campaign_after(plan, directory)
    cut = read_recording(directory / "campaign-001.mcap")
    assert cut.truncated and 30 <= len(cut.poses) < 118
    resumed = run_katanad("run-campaign", str(plan), "--resume", str(directory), timeout=300)
    assert resumed.returncode == 0, resumed.stdout + resumed.stderr
    both = read_recording(*sorted(directory.glob("campaign-*.mcap")))
    assert [p["pose_index"] for p in both.poses] == list(range(118))


def test_params_read_write_and_restore_over_kni(emulator: EmulatorProcess, tmp_path: Path) -> None:
    plan = _plan(emulator, tmp_path / "lab")
    config = tmp_path / "lab" / "katana450.cfg"
    backup = tmp_path / "backup.yaml"
    read = run_katanad("params", "read", "--plan", str(plan), "--out", str(backup))
    assert read.returncode == 0, read.stderr
    original = yaml.safe_load(backup.read_text(encoding="utf-8"))["parameters"]
    changed = dict(original, theta2=original["theta2"] + 0.01, a3=original["a3"] + 0.02)
    new_file = tmp_path / "new.yaml"
    new_file.write_text(yaml.safe_dump({"parameters": changed}), encoding="utf-8")
    written = run_katanad("params", "write", str(new_file), "--plan", str(plan))
    assert written.returncode == 0, written.stderr
    assert "KNI configuration" in written.stdout
    assert re.search(r"theta2\s+" + re.escape(f"{changed['theta2']:.6f}"), written.stdout)
    kni = parse_config(config.read_bytes(), str(config))
    assert kni.segments_mm[1] == pytest.approx(changed["a3"], abs=1e-9)
    restored = run_katanad("params", "restore", str(backup), "--plan", str(plan))
    assert restored.returncode == 0, restored.stderr
    again = run_katanad("params", "read", "--plan", str(plan), "--out", str(tmp_path / "a.yaml"))
    assert again.returncode == 0, again.stderr
    assert yaml.safe_load((tmp_path / "a.yaml").read_text(encoding="utf-8"))["parameters"] == (
        original
    )
    # Restoring what the configuration held gives its bytes back, apart from nothing at all.
    assert config.read_bytes() == KNI_CONFIG.read_bytes()


def test_a_kni_arm_calibrates_as_well_as_a_canopen_one(tmp_path: Path) -> None:
    """The same emulated arm, plan and poses through either controller: the held-out error
    after calibration agrees within 20 %.

    That error is itself a noisy figure: the tracker's noise is drawn per frame, and which
    frames a pose gets depends on timing. Over 20 pairs of runs (2026-12-21) the KNI/CANopen
    ratio was 1.006 on average with a standard deviation of 0.051 (0.925 .. 1.117), so the
    10 % this test once allowed failed about one run in twenty (seen at 0.898); 20 % is four
    deviations. A controller that moved the arm wrongly is off by far more: the error before
    calibration is 30 times this one."""
    after = {}
    for emulate in ("canopen", "kni"):
        plan = small_plan(
            bus={"emulate": emulate},
            poses={"count": 118, "seed": 11},
            write_back={"mode": "dry-run"},
            verification={"enabled": False},
            # The arm check off: its moves differ between the controllers (KNI's polling), and
            # with them the emulated servo's settling draws; the poses' then are the same.
            check={"enabled": False},
        )
        outcome = Campaign(plan, tmp_path / emulate).run()
        assert outcome.status == "done", outcome.message
        assert outcome.result is not None and outcome.result.validation is not None
        after[emulate] = outcome.result.validation["after"]["dp"]
    assert after["kni"] == pytest.approx(after["canopen"], rel=0.20), after
