"""Figures a lab engineer looks at instead of tables: influence bars, errors per pose, the ISO
9283 clouds. SVG, drawn by ``katanad.svg`` (why not matplotlib: see there)."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np

from katanad.calibration.influence import Influence
from katanad.kinematics.model import PARAMETER_NAMES, FloatArray
from katanad.metrology.iso9283 import PoseCharacteristics
from katanad.svg import Figure, Style

BLUE, RED, GREEN = "#4c72b0", "#c44e52", "#55a868"


def plot_influence(result: Influence, path: Path, poses: int) -> None:
    """The paper's Figure 3: mean influence per parameter as bars, the maximum as a marker."""
    fig = Figure(1100, 460, f"Influence of +0.05 deg / +0.1 mm per parameter over {poses} poses")
    ax = fig.add_axes(75, 40, 1005, 340)
    ax.categories = PARAMETER_NAMES
    ax.grid_x = False
    x = np.arange(len(PARAMETER_NAMES))
    ax.bars(x, result.mean_mm, BLUE, label="mean")
    ax.points(x, result.max_mm, Style(RED, "_"), label="max")
    ax.ylabel = "tool displacement, mm"
    fig.save(path)


def plot_pose_errors(
    path: Path,
    series: Mapping[str, tuple[FloatArray, FloatArray]],
    xlabel: str,
    styles: Mapping[str, Style] | None = None,
) -> None:
    """Position error |dP| per pose, one (x, error) series per label, on a log scale."""
    fig = Figure(1000, 410)
    ax = fig.add_axes(75, 40, 900, 310)
    ax.ylog = True
    ax.show_legend = False  # above the axes: inside, it would hide points
    for label, (x, error) in series.items():
        ax.points(x, error, (styles or {}).get(label, Style(line=True)), label=label)
    ax.xlabel = xlabel
    ax.ylabel = "|dP|, mm"
    fig.legend(ax.legend_entries(), 75, 8)
    fig.save(path)


#: The two views of ``plot_iso9283``: (title, horizontal axis, vertical axis), 0 = x, 1 = y, 2 = z.
_ISO_VIEWS = (("top view", 0, 1), ("side view", 0, 2))
#: One view's cell in the figure, pixels: width, height; the axes' margins within it.
_CELL = (300, 300)
_MARGIN = (62, 48, 14, 52)  # left, top, right, bottom


def plot_iso9283(
    path: Path,
    result: Mapping[str, PoseCharacteristics],
    attained_mm: Mapping[str, FloatArray],
    title: str,
) -> None:
    """ISO 9283 pose accuracy and repeatability: a column per pose (P1..P5), its attained
    positions (n, 3) as deviations from the commanded one (the origin), seen from above (x-y)
    and from the side (x-z); AP as an arrow from the commanded point to the barycentre, RP as
    a circle of radius RP about it (the RP sphere's outline in either view)."""
    names = list(result)
    width, height = _CELL
    left, top, right, bottom = _MARGIN
    fig = Figure(width * len(names) + 20, height * len(_ISO_VIEWS) + 75, title)
    labels = "xyz"
    for column, name in enumerate(names):
        pose = result[name]
        cloud = np.asarray(attained_mm[name], dtype=float) - pose.commanded_mm
        bary = pose.barycentre_mm - pose.commanded_mm
        for row, (view, h, v) in enumerate(_ISO_VIEWS):
            ax = fig.add_axes(
                10 + column * width + left,
                30 + row * height + top,
                width - left - right,
                height - top - bottom,
            )
            ax.equal = True
            ax.show_legend = False
            ax.points(cloud[:, h], cloud[:, v], Style(BLUE, ".", size=2, opacity=0.6), "attained")
            ax.points([0.0], [0.0], Style("black", "+"), "commanded")
            ax.points([bary[h]], [bary[v]], Style(RED, "x"), "barycentre")
            if pose.AP_mm > 0.0:
                ax.arrow((0.0, 0.0), (float(bary[h]), float(bary[v])), RED)
            ax.circle((float(bary[h]), float(bary[v])), pose.RP_mm, GREEN, "RP")
            ax.xlabel = f"d{labels[h]}, mm"
            ax.ylabel = f"d{labels[v]}, mm"
            ax.title = f"{name} {view}"
            if row == 0:
                ax.title = f"{ax.title}\nAP {pose.AP_mm:.3f} mm, RP {pose.RP_mm:.3f} mm"
    if fig.axes:
        entries = fig.axes[0].legend_entries()
        entries.insert(3, ("AP", Style(RED, None, line=True)))
        fig.legend(entries, 10 + left, fig.height - 28)
    fig.save(path)
