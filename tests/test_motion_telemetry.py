"""During a campaign the arm's joints are published while it moves, not only where it stops
(issue 26: the live view's URDF and ``/tf`` follow the arm; Zenoh's ``state/joints`` too)."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from campaign_plans import small_plan

from katanad.campaign.runner import Campaign
from katanad.telemetry import MOVING_JOINTS_HZ, CampaignTelemetry


class JointsSeen:
    """A telemetry sink keeping every ``state/joints`` payload."""

    def __init__(self) -> None:
        self.states: list[Mapping[str, Any]] = []

    def published(self, suffix: str, payload: Mapping[str, Any]) -> None:
        if suffix == "state/joints":
            self.states.append(payload)

    def recorded(self, topic: str, message: Mapping[str, Any]) -> None:
        pass


def test_the_joints_are_published_while_the_arm_moves_at_most_ten_times_a_second(
    tmp_path: Path,
) -> None:
    plan = small_plan(
        bus={"speed": 50.0},
        poses={"count": 20, "seed": 3},
        check={"enabled": False},
        verification={"enabled": False},
        write_back={"mode": "dry-run"},
    )
    seen = JointsSeen()
    campaign = Campaign(
        plan, tmp_path / "c", CampaignTelemetry(None, plan.robot, [seen]), echo=lambda _: None
    )
    outcome = campaign.run()
    assert outcome.status == "done", outcome.message
    moving = [s for s in seen.states if s["moving"]]
    # 20 poses, 21 moves (the first from where the arm stood): most are told on the way, and
    # each pose where it was measured.
    assert len(moving) >= 5, f"{len(seen.states)} joint states, {len(moving)} while moving"
    assert len(seen.states) - len(moving) >= 20
    stamps = np.array([s["stamp"] for s in moving])
    assert np.all(np.diff(stamps) >= 1.0 / MOVING_JOINTS_HZ - 0.01)
