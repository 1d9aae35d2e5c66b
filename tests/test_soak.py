"""Soak: consecutive campaigns with faults drawn at random (seeded), resumed when interrupted.

Asserts, over every run, that each pose a campaign reported complete is in its recordings exactly
once, and that no run ends with a joint still moving. Bounded (about a minute at speed 0); runs
in CI, and `pytest --skip-soak` leaves it out locally.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from campaign_plans import small_plan

from katanad.campaign.hardware import Emulators, connect, start_emulators
from katanad.campaign.runner import Campaign
from katanad.drivers.katana.cia402 import Status
from katanad.recording.reader import read_recording

pytestmark = pytest.mark.soak

Fault = Callable[[Emulators], None]


def _occlude(emulators: Emulators) -> None:
    emu = emulators.tracker
    emu.config = dataclasses.replace(emu.config, occluded_markers=frozenset({1}))


def _silence(emulators: Emulators) -> None:
    emulators.arm.silence(2)
    time.sleep(1.0)  # > 3 heartbeat periods


FAULTS: dict[str, Fault] = {
    "tracker-drop": lambda emu: emu.tracker.disconnect_clients(),
    "occlusion": _occlude,
    "collision": lambda emu: emu.arm.force_following_error(4),
    "heartbeat": _silence,
    "frame-loss": lambda emu: [emu.arm.drop_frames(0x580 + n, 1) for n in range(1, 6)],
    "stop-request": lambda emu: None,  # handled by the runner's stop event below
}


class Injector:
    """Progress callback that fires one fault once, at the first pose measured from ``at`` on."""

    def __init__(
        self, emulators: Emulators, campaign: Campaign, name: str, at: int, counts: dict[str, int]
    ) -> None:
        self.emulators, self.campaign = emulators, campaign
        self.name, self.at, self.counts = name, at, counts
        self.fired = False

    def __call__(self, progress: dict[str, Any]) -> None:
        if progress["phase"] != "acquiring" or progress["pose"] < self.at or self.fired:
            return
        self.fired = True
        self.counts[self.name] += 1
        if self.name == "stop-request":
            self.campaign.request_stop()
        else:
            FAULTS[self.name](self.emulators)


def test_campaigns_with_random_faults_lose_nothing(tmp_path: Path) -> None:
    rng = np.random.default_rng(2026)
    injected: dict[str, int] = dict.fromkeys(FAULTS, 0)
    reported = recorded = runs = 0
    deadline = time.monotonic() + 150
    # Every kind of fault comes up, in a seeded random order, more than once.
    schedule = [str(f) for _ in range(3) for f in rng.permutation(list(FAULTS))]
    for k in range(12):
        if time.monotonic() > deadline:
            break
        policy = "skip-pose" if rng.random() < 0.5 else "abort"
        plan = small_plan(
            poses={"count": 24, "seed": k},
            motion={"on_collision": policy},
            sampling={"frames": 8, "min_frames": 6, "retries": 1},
            verification={"enabled": False},
            check={"enabled": False},  # the faults are the acquisition's, not a miswired arm's
        )
        directory = tmp_path / f"c{k}"
        done: dict[str, Any] = {"status": None, "measured": 0}
        while done["status"] != "done":
            name = schedule.pop(0) if schedule else "stop-request"
            at = int(rng.integers(1, 20))
            with start_emulators(plan) as emulators, connect(plan, emulators) as hw:
                campaign = (
                    Campaign.resume(directory, echo=lambda _: None)
                    if directory.exists()
                    else Campaign(plan, directory, echo=lambda _: None)
                )

                campaign.on_progress = Injector(emulators, campaign, name, at, injected)
                outcome = campaign.run(hw)
                runs += 1
                # No joint left moving: every drive quick-stopped, or at rest on its target.
                for drive in emulators.arm.drives.values():
                    assert (
                        drive.state in ("quick_stop", "fault")
                        or drive.statusword() & Status.TARGET_REACHED
                    )
            done = {"status": outcome.status, "measured": outcome.poses_measured}
            assert outcome.status in ("done", "interrupted"), outcome.message
        poses = read_recording(*sorted(directory.glob("campaign-*.mcap"))).topic("/campaign/poses")
        indices = [p["pose_index"] for p in poses]
        assert len(indices) == len(set(indices))  # nothing measured twice
        reported += done["measured"]
        recorded += len(indices)
        assert done["measured"] == len(indices)  # every reported pose is on disk
    print(
        f"soak: {runs} runs, faults injected {injected}, poses reported {reported}, recorded {recorded}"
    )
    assert runs >= 12 and all(count >= 2 for count in injected.values()), injected
