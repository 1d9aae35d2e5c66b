"""katanad's SVG figures (katanad/svg.py, katanad/plots.py), read back as XML: each series
holds one mark per point, in the place its value puts it."""

from __future__ import annotations

import re
from pathlib import Path
from xml.etree import ElementTree

import numpy as np
import pytest

from katanad.arm.coding import STOCK_LIMITS_DEG
from katanad.calibration.influence import influence
from katanad.kinematics.model import PARAMETER_NAMES
from katanad.plots import plot_influence, plot_pose_errors
from katanad.poses.iso9283 import WorkspaceLimits, cube_poses
from katanad.svg import Style, decade_label, nice_ticks, tick_label

SVG = "{http://www.w3.org/2000/svg}"


def _root(path: Path) -> ElementTree.Element:
    return ElementTree.parse(path).getroot()  # raises on a file that is not well-formed XML


def test_ticks_fall_on_round_steps_covering_the_range() -> None:
    ticks, step = nice_ticks(-0.03, 0.47)
    assert step == 0.1 and ticks.tolist() == pytest.approx([0.0, 0.1, 0.2, 0.3, 0.4])
    assert [tick_label(t, step) for t in ticks] == ["0.0", "0.1", "0.2", "0.3", "0.4"]
    ticks, step = nice_ticks(0, 13)
    assert step == 2.5 and [tick_label(t, step) for t in ticks][:3] == ["0.0", "2.5", "5.0"]
    ticks, step = nice_ticks(-120, 40)
    assert step == 50 and [tick_label(t, step) for t in ticks] == ["-100", "-50", "0"]
    assert tick_label(-1e-17, 0.1) == "0.0"  # never "-0.0"
    assert [decade_label(k) for k in (-3, 0, 2, 6)] == ["0.001", "1", "100", "1e6"]


def test_pose_errors_are_marked_per_pose_higher_for_larger_errors(tmp_path: Path) -> None:
    x = np.arange(6.0)
    before = np.array([0.5, 0.8, 0.3, 0.9, 0.4, 0.6])
    after = np.array([0.02, 0.01, 0.0, np.nan, 0.03, 0.015])  # 0 and NaN have no place on a log
    path = tmp_path / "errors.svg"
    plot_pose_errors(
        path, {"before": (x, before), "after": (x, after)}, "pose", {"after": Style(marker="o")}
    )
    root = _root(path)
    (shown_before,) = root.findall(f".//{SVG}g[@data-label='before']")
    (shown_after,) = root.findall(f".//{SVG}g[@data-label='after']")
    assert len(shown_after.findall(f"{SVG}circle")) == 4
    ys = np.array([float(c.get("cy", "")) for c in shown_before.findall(f"{SVG}circle")])
    xs = np.array([float(c.get("cx", "")) for c in shown_before.findall(f"{SVG}circle")])
    assert len(ys) == 6
    np.testing.assert_array_equal(np.argsort(ys), np.argsort(-before))  # larger: higher up
    assert np.all(np.diff(xs) > 0)
    # a log axis: equal ratios are equal distances (0.4 -> 0.8 as 0.3 -> 0.6)
    assert ys[4] - ys[1] == pytest.approx(ys[2] - ys[5], abs=0.15)
    texts = [t.text for t in root.iter(f"{SVG}text")]
    assert "|dP|, mm" in texts and "pose" in texts and {"0.01", "0.1", "1"} <= set(texts)


def test_the_influence_bars_are_as_tall_as_the_mean_influence(tmp_path: Path) -> None:
    result = influence(cube_poses(WorkspaceLimits.of(STOCK_LIMITS_DEG)).q_deg[:20])
    path = tmp_path / "influence.svg"
    plot_influence(result, path, 20)
    root = _root(path)
    bars = root.findall(f".//{SVG}g[@class='bars']/{SVG}rect")
    heights = np.array([float(b.get("height", "")) for b in bars])
    assert len(bars) == len(PARAMETER_NAMES)
    np.testing.assert_allclose(
        heights / heights.max(), result.mean_mm / result.mean_mm.max(), atol=0.01
    )
    (maxima,) = root.findall(f".//{SVG}g[@data-label='max']")
    assert len(maxima) == len(PARAMETER_NAMES)
    labels = [t.text for t in root.iter(f"{SVG}text")]
    assert all(name in labels for name in PARAMETER_NAMES)
    assert "over 20 poses" in (root.find(f"{SVG}text").text or "")  # the title


def test_a_figure_s_text_is_escaped(tmp_path: Path) -> None:
    path = tmp_path / "errors.svg"
    plot_pose_errors(path, {"a < b & c": (np.arange(2.0), np.ones(2))}, "<pose>")
    texts = [t.text for t in _root(path).iter(f"{SVG}text")]
    assert "a < b & c" in texts and "<pose>" in texts
    assert re.search(r"<text[^>]*>&lt;pose&gt;</text>", path.read_text(encoding="utf-8"))
