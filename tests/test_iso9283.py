"""The ISO 9283 test on the emulated arm: `katanad iso9283` as a command, and a campaign's test
before and after write-back. AP and RP are computed here from the recorded attained poses, by
the standard's formulas written out independently of katanad, and must match iso9283.json."""

from __future__ import annotations

import json
import threading
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from campaign_plans import small_plan
from cli import run_katanad

from katanad.campaign.runner import Campaign
from katanad.errors import InputError
from katanad.recording.reader import read_recording

POSES = ("P1", "P2", "P3", "P4", "P5")
#: The arm check off in the calibration campaigns here (tests/test_check.py has its own): it
#: measures nothing the ISO 9283 test or the calibration uses.
NO_CHECK = {"enabled": False}


def _plan_file(tmp_path: Path, **verification: Any) -> Path:
    plan = small_plan(verification={"iso9283_cycles": 8, **verification})
    path = tmp_path / "plan.yaml"
    path.write_text(yaml.safe_dump(plan.document()), encoding="utf-8")
    return path


def _attained(directory: Path, model: str) -> list[dict[str, Any]]:
    recording = read_recording(*sorted(directory.glob("campaign-*.mcap")))
    return [r for r in recording.topic("/iso9283/attained") if r["model"] == model]


def _wrapped(angle: np.ndarray) -> np.ndarray:
    return (angle + 180.0) % 360.0 - 180.0


def _independent(records: list[dict[str, Any]], pose: str) -> dict[str, float]:
    """ISO 9283 §7.2.1 / §7.2.2 from the records of one pose."""
    mine = [r for r in records if r["pose"] == pose]
    x = np.array([r["attained_mm"] for r in mine])
    commanded = np.array(mine[0]["commanded_mm"])
    barycentre = x.mean(axis=0)
    distances = np.sqrt(((x - barycentre) ** 2).sum(axis=1))
    angles = _wrapped(
        np.array([r["attained_abc_deg"] for r in mine])
        - np.array([r["commanded_abc_deg"] for r in mine])
    )
    out = {
        "AP_mm": float(np.sqrt(((barycentre - commanded) ** 2).sum())),
        "RP_mm": float(distances.mean() + 3 * distances.std(ddof=1)),
    }
    for i, axis in enumerate("abc"):
        out[f"AP_{axis}_deg"] = float(angles[:, i].mean())
        out[f"RP_{axis}_deg"] = float(3 * angles[:, i].std(ddof=1))
    return out


def test_the_iso9283_command_reports_ap_and_rp_as_the_standard_defines_them(
    tmp_path: Path,
) -> None:
    directory = tmp_path / "iso"
    done = run_katanad("iso9283", str(_plan_file(tmp_path)), "--out", str(directory))
    assert done.returncode == 0, done.stdout + done.stderr
    result = json.loads((directory / "iso9283.json").read_text(encoding="utf-8"))
    assert (result["cycles"], result["plane"]) == (8, "C1-C2-C7-C8")
    records = _attained(directory, "stored")
    assert len(records) == 8 * 5
    # every cycle visits P1..P5 in order
    assert [r["pose"] for r in records] == list(POSES) * 8
    assert [r["cycle"] for r in records] == [c for c in range(1, 9) for _ in POSES]
    for pose in POSES:
        expected = _independent(records, pose)
        for key, value in expected.items():
            assert result["poses"][pose][key] == pytest.approx(value, abs=1e-9), (pose, key)
    # P1 is the centroid of P2..P5, and all five lie in one plane (of the cube's diagonals)
    commanded = np.array([result["poses"][p]["commanded_mm"] for p in POSES])
    np.testing.assert_allclose(commanded[0], commanded[1:].mean(axis=0), atol=1e-9)
    normal = np.cross(commanded[2] - commanded[1], commanded[4] - commanded[1])
    assert np.abs((commanded - commanded[1]) @ normal).max() < 1e-6 * np.linalg.norm(normal)
    assert (directory / "iso9283.svg").stat().st_size > 0
    report = (directory / "report.md").read_text(encoding="utf-8")
    assert "| pose | AP_P mm |" in report and "| P5 |" in report


def test_a_campaign_reports_ap_before_and_after_and_rp_unchanged(tmp_path: Path) -> None:
    plan = small_plan(verification={"iso9283": True, "iso9283_cycles": 30}, check=NO_CHECK)
    outcome = Campaign(plan, tmp_path / "c", echo=lambda _: None).run()
    assert outcome.status == "done", outcome.message
    old, new = outcome.iso9283["old"]["poses"], outcome.iso9283["new"]["poses"]
    ap = {m: np.mean([t[p]["AP_mm"] for p in POSES]) for m, t in (("old", old), ("new", new))}
    rp = {m: np.mean([t[p]["RP_mm"] for p in POSES]) for m, t in (("old", old), ("new", new))}
    assert ap["new"] < 0.1 * ap["old"], ap  # calibration changes accuracy...
    assert rp["new"] == pytest.approx(rp["old"], rel=0.2), rp  # ...not repeatability
    saved = json.loads((tmp_path / "c" / "result.json").read_text(encoding="utf-8"))
    assert set(saved["iso9283"]) == {"old", "new"}
    for model in ("old", "new"):
        records = _attained(tmp_path / "c", model)
        assert saved["iso9283"][model]["poses"]["P3"]["RP_mm"] == pytest.approx(
            _independent(records, "P3")["RP_mm"], abs=1e-9
        )
        assert (tmp_path / "c" / f"iso9283-{model}.json").is_file()
    report = (tmp_path / "c" / "report.md").read_text(encoding="utf-8")
    assert "| pose | AP old mm | AP new mm | RP old mm | RP new mm |" in report


def test_a_test_stopped_half_way_resumes_where_it_left_off(tmp_path: Path) -> None:
    plan = small_plan(verification={"iso9283_cycles": 6})
    stop = threading.Event()

    def stop_at_pose_13(progress: dict[str, Any]) -> None:
        if progress["phase"].startswith("iso9283") and progress["pose"] == 13:
            stop.set()

    first = Campaign(plan, tmp_path / "t", stop=stop, progress=stop_at_pose_13, iso9283_only=True)
    assert first.run().status == "interrupted"
    assert len(_attained(tmp_path / "t", "stored")) == 13
    again = Campaign.resume(tmp_path / "t", iso9283_only=True, echo=lambda _: None).run()
    assert again.status == "done", again.message
    records = _attained(tmp_path / "t", "stored")
    assert [(r["cycle"], r["pose"]) for r in records] == [
        (c, p) for c in range(1, 7) for p in POSES
    ]  # none measured twice, none missing
    result = json.loads((tmp_path / "t" / "iso9283.json").read_text(encoding="utf-8"))
    assert result["poses"]["P1"]["RP_mm"] == pytest.approx(
        _independent(records, "P1")["RP_mm"], abs=1e-9
    )
    # A finished test is not run again.
    with pytest.raises(Exception, match="already done"):
        Campaign.resume(tmp_path / "t", iso9283_only=True).run()


def test_bad_options_are_refused_naming_the_key(tmp_path: Path) -> None:
    refused = run_katanad(
        "iso9283", str(_plan_file(tmp_path)), "--out", str(tmp_path / "x"), "--cycles", "1"
    )
    assert refused.returncode == 2
    assert "verification.iso9283_cycles: expected an integer in [2, 100], got 1" in refused.stderr
    assert "Traceback" not in refused.stderr
    assert not (tmp_path / "x").exists()  # refused before anything was made or moved


def test_a_directory_is_resumed_only_as_what_it_is(tmp_path: Path) -> None:
    campaign = small_plan(poses={"count": 20}, verification={"enabled": False}, check=NO_CHECK)
    stop = threading.Event()

    def stop_at_pose_5(progress: dict[str, Any]) -> None:
        if progress["phase"] == "acquiring" and progress["pose"] == 5:
            stop.set()

    Campaign(campaign, tmp_path / "c", stop=stop, progress=stop_at_pose_5).run()
    with pytest.raises(InputError, match="a calibration campaign, not an ISO 9283 test"):
        Campaign.resume(tmp_path / "c", iso9283_only=True).run()
    test = small_plan(verification={"iso9283_cycles": 4})
    halted = threading.Event()

    def stop_at_iso_pose_3(progress: dict[str, Any]) -> None:
        if progress["phase"].startswith("iso9283") and progress["pose"] == 3:
            halted.set()

    iso = Campaign(
        test, tmp_path / "t", stop=halted, progress=stop_at_iso_pose_3, iso9283_only=True
    )
    assert iso.run().poses_measured == 3  # what an interrupted test reports it measured
    with pytest.raises(InputError, match="an ISO 9283 test, not a calibration campaign"):
        Campaign.resume(tmp_path / "t").run()
