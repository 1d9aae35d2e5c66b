"""Pose sampling statistics on synthetic frames: rejection of invalid and outlying frames."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from katanad.drivers.tracker.errors import InsufficientFramesError, TrackerTimeoutError
from katanad.drivers.tracker.measurement import TrackerFrame
from katanad.drivers.tracker.sampling import (
    SamplingCriteria,
    collect_frames,
    sample_pose,
    summarise_frames,
)
from katanad.drivers.tracker.transform import IDENTITY_BASE, PAPER_BASE

TOOL_TRACKER = np.array([384.0, -145.0, 348.8])
TOOL_ROTATION = Rotation.from_euler("x", 90, degrees=True).as_matrix()


def noisy_frames(n: int, sigma: float, seed: int = 0) -> list[TrackerFrame]:
    rng = np.random.default_rng(seed)
    wobble = Rotation.from_rotvec(rng.normal(0, np.radians(0.01), (n, 3))).as_matrix()
    return [
        TrackerFrame(
            frame=100 + i,
            timestamp=float(i),
            valid=True,
            position=TOOL_TRACKER + rng.normal(0, sigma, 3),
            rotation=TOOL_ROTATION @ wobble[i],
            rms_mm=0.01,
        )
        for i in range(n)
    ]


class ListSource:
    """A frame source over a fixed list, then silence (as a tracker that stops sending)."""

    def __init__(self, frames: list[TrackerFrame]) -> None:
        self._frames = list(frames)

    def next_frame(self, timeout_s: float) -> TrackerFrame:
        if not self._frames:
            raise TrackerTimeoutError("no more frames")
        return self._frames.pop(0)

    def discard_pending(self) -> None:
        """Nothing is pending in a list."""


def test_mean_and_std_in_the_base_frame() -> None:
    sigma = 0.01
    sample = summarise_frames(noisy_frames(400, sigma), PAPER_BASE, SamplingCriteria(frames=400))
    np.testing.assert_allclose(sample.position, [329.0, -200.0, 147.3], atol=4 * sigma / 20)
    assert sample.std == pytest.approx([sigma] * 3, rel=0.15)
    np.testing.assert_allclose(sample.rotation, TOOL_ROTATION, atol=1e-4)
    assert sample.rotation_std_deg == pytest.approx([0.01] * 3, rel=0.15)
    assert (sample.count, sample.requested, sample.invalid, sample.outliers, sample.missed) == (
        400,
        400,
        0,
        0,
        0,
    )


def test_invalid_outlying_and_missed_frames_are_counted_and_left_out() -> None:
    frames = noisy_frames(50, 0.01)
    frames[3] = TrackerFrame(frames[3].frame, 0.0, valid=False, reason="tool 01 missing")
    frames[7] = TrackerFrame(  # a fit the tracker itself found poor
        frames[7].frame, 0.0, valid=True, position=TOOL_TRACKER, rotation=TOOL_ROTATION, rms_mm=0.5
    )
    for i in (10, 20):  # reflections: 0.5 mm off along y
        frames[i] = TrackerFrame(
            frames[i].frame,
            0.0,
            valid=True,
            position=frames[i].position + np.array([0.0, 0.5, 0.0]),
            rotation=frames[i].rotation,
            rms_mm=0.01,
        )
    del frames[30:33]  # three frame numbers never arrived
    sample = summarise_frames(frames, IDENTITY_BASE, SamplingCriteria(frames=50))
    assert (sample.count, sample.invalid, sample.outliers, sample.missed) == (43, 2, 2, 3)
    np.testing.assert_allclose(sample.position, TOOL_TRACKER, atol=0.01)
    assert np.all(sample.std < 0.02)


def test_too_few_good_frames_is_reported_with_the_counts() -> None:
    frames = noisy_frames(20, 0.01)
    for i in range(0, 20, 3):
        frames[i] = TrackerFrame(frames[i].frame, 0.0, valid=False, reason="occluded")
    source = ListSource(frames[:18])
    with pytest.raises(InsufficientFramesError, match="only 12 good tracker frames of 20") as err:
        sample_pose(source, IDENTITY_BASE, SamplingCriteria(frames=20, timeout_s=1.0))
    assert (err.value.good, err.value.required, err.value.invalid) == (12, 16, 6)
    with pytest.raises(InsufficientFramesError, match="only 0 good"):
        summarise_frames([], IDENTITY_BASE, SamplingCriteria(frames=5))


def test_a_noiseless_tracker_keeps_every_frame() -> None:
    frames = noisy_frames(30, 0.0)
    sample = summarise_frames(frames, IDENTITY_BASE, SamplingCriteria(frames=30))
    assert sample.count == 30
    np.testing.assert_allclose(sample.std, 0.0, atol=1e-12)


def test_collect_stops_at_the_overall_timeout() -> None:
    assert len(collect_frames(ListSource(noisy_frames(5, 0.01)), 10, timeout_s=1.0)) == 5
    assert len(collect_frames(ListSource(noisy_frames(5, 0.01)), 3, timeout_s=1.0)) == 3


def test_criteria_are_checked() -> None:
    assert SamplingCriteria(frames=50, min_good_fraction=0.8).min_good == 40
    assert SamplingCriteria(frames=3, min_good_fraction=0.5).min_good == 2
    with pytest.raises(ValueError):
        SamplingCriteria(frames=0)
    with pytest.raises(ValueError):
        SamplingCriteria(min_good_fraction=1.5)
