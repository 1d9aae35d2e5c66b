"""``katanad influence``: how much each parameter moves the tool over a pose set (Figure 3)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from katanad.arm.coding import STOCK_LIMITS_DEG
from katanad.calibration.influence import influence
from katanad.errors import InputError
from katanad.interchange.csv import read_joint_angles
from katanad.kinematics.model import PARAMETER_NAMES
from katanad.plots import plot_influence
from katanad.poses.iso9283 import WorkspaceLimits, cube_poses


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("influence", help="parameter influence on the tool position (paper Fig. 3)")
    p.add_argument(
        "--poses",
        type=Path,
        help="CSV with q1..q5, inside a stock arm's ranges (default: the 118 ISO 9283 cube poses)",
    )
    p.add_argument(
        "--json", action="store_true", help="print {poses, influence: {name: {mean, max}}}"
    )
    p.add_argument("--plot", type=Path, help="write the bar chart (SVG, a .svg file)")
    p.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    if args.plot is not None and args.plot.suffix.lower() != ".svg":
        # Checked first: a wrong name found after the work would waste it.
        raise InputError(f"--plot {args.plot}: katanad draws its figures as SVG; name a .svg file")
    if args.poses:
        q = read_joint_angles(args.poses, STOCK_LIMITS_DEG)
    else:
        q = cube_poses(WorkspaceLimits.of(STOCK_LIMITS_DEG)).q_deg
    result = influence(q)
    if args.json:
        print(json.dumps({"poses": int(q.shape[0]), "influence": result.summary()}, indent=1))
    else:
        print(f"influence over {q.shape[0]} poses (tool displacement, mm)")
        print(f"{'parameter':<10}{'mean':>10}{'max':>10}")
        for name, m, x in zip(PARAMETER_NAMES, result.mean_mm, result.max_mm, strict=True):
            print(f"{name:<10}{m:>10.4f}{x:>10.4f}")
    if args.plot is not None:
        plot_influence(result, args.plot, int(q.shape[0]))
    return 0
