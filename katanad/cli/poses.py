"""``katanad poses PLAN.yaml [--csv FILE]``: the plan's poses, ordered, without hardware."""

from __future__ import annotations

import argparse
from pathlib import Path

from katanad.arm.backends import planned_joint_limits
from katanad.calibration.problem import Measurements
from katanad.campaign.poses import describe, plan_poses
from katanad.interchange.csv import write_measurements
from katanad.kinematics.forward import forward_kinematics
from katanad.plan import load_plan
from katanad.progress import Throttled, stderr_line


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("poses", help="generate and order a plan's poses (no hardware)")
    p.add_argument("plan", type=Path, help="campaign plan YAML")
    p.add_argument("--csv", type=Path, help="write the ordered poses (q1..q5 and nominal x, y, z)")
    p.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    plan = load_plan(args.plan)
    poses = plan_poses(
        plan, planned_joint_limits(plan.bus), Throttled(stderr_line("katanad poses"))
    )
    print(describe(poses))
    if args.csv is not None:
        q = poses.q_deg
        ids = tuple(f"pose{i:03d}" for i in range(len(q)))
        write_measurements(args.csv, Measurements(q, forward_kinematics(q).position, None, ids))
        print(f"{len(q)} poses written to {args.csv} (x, y, z: the nominal model's tool point)")
    return 0
