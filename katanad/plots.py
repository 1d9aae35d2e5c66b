"""Figures a lab engineer looks at instead of tables: influence bars, errors per pose."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # files only: katanad never opens a window

import matplotlib.pyplot as plt

from katanad.calibration.influence import Influence
from katanad.kinematics.model import PARAMETER_NAMES, FloatArray


def plot_influence(result: Influence, path: Path, poses: int) -> None:
    """The paper's Figure 3: mean influence per parameter as bars, the maximum as a marker."""
    fig, ax = plt.subplots(figsize=(11, 4.5), layout="constrained")
    x = range(len(PARAMETER_NAMES))
    ax.bar(x, result.mean_mm, color="#4c72b0", label="mean")
    ax.plot(x, result.max_mm, "_", color="#c44e52", markersize=14, markeredgewidth=2, label="max")
    ax.set_xticks(list(x), PARAMETER_NAMES, rotation=60)
    ax.set_ylabel("tool displacement, mm")
    ax.set_title(f"Influence of +0.05 deg / +0.1 mm per parameter over {poses} poses")
    ax.legend()
    ax.grid(axis="y", alpha=0.3)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_pose_errors(
    path: Path,
    series: Mapping[str, tuple[FloatArray, FloatArray]],
    xlabel: str,
    styles: Mapping[str, dict[str, Any]] | None = None,
) -> None:
    """Position error |dP| per pose, one (x, error) series per label, on a log scale."""
    fig, ax = plt.subplots(figsize=(10, 4), layout="constrained")
    for label, (x, error) in series.items():
        ax.plot(
            x, error, **(styles or {}).get(label, {"marker": ".", "linestyle": "-"}), label=label
        )
    ax.set_xlabel(xlabel)
    ax.set_ylabel("|dP|, mm")
    ax.set_yscale("log")
    ax.legend()
    ax.grid(alpha=0.3)
    fig.savefig(path, dpi=110)
    plt.close(fig)
