"""What a campaign ended with, and the improvement its calibration made."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from katanad.calibration.identify import CalibrationResult
from katanad.campaign.verify import Verification
from katanad.drivers.errors import WriteReport


@dataclass
class Outcome:
    directory: Path
    campaign_id: str
    status: str  # done | interrupted | failed
    poses_planned: int
    poses_measured: int
    skipped: list[int] = field(default_factory=list)
    result: CalibrationResult | None = None
    written: bool = False
    write_failure: WriteReport | None = None  # what the arm holds after a failed write-back
    verification: Verification | None = None
    #: Why verification rejected the model written (not better than the old one), and whether
    #: the model the arm held before the campaign was written back after it.
    rejected: str | None = None
    put_back: bool = False
    #: Per model (old, new; stored for `katanad iso9283`): the ISO 9283 test's iso9283.json.
    iso9283: dict[str, dict[str, Any]] = field(default_factory=dict)
    message: str = ""


def improvement(result: CalibrationResult) -> float:
    errors = result.validation or {
        "before": result.calibration_error["before"],
        "after": result.calibration_error["after"],
    }
    before, after = errors["before"]["dp"], errors["after"]["dp"]
    return 0.0 if before <= 0 else 1.0 - after / before


def improvement_text(result: CalibrationResult) -> str:
    where = "held-out" if result.validation else "calibration"
    errors = result.validation or result.calibration_error
    return f"{result.method}: {where} mean |dP| {errors['before']['dp']:.4f} -> {errors['after']['dp']:.4f} mm"
