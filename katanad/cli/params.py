"""``katanad params read|write|restore``: the kinematic model stored in the arm's nodes.

The bus is the one a plan names (``--plan``); ``write`` and ``restore`` use the driver's
all-or-nothing write (read back, store, roll back on any failure). ``restore`` is ``write`` of a
backup, e.g. the ``params-before.yaml`` every campaign leaves in its directory.
"""

from __future__ import annotations

import argparse
import zlib
from pathlib import Path

from drivers.katana.arm import KatanaArm
from katanad.campaign.hardware import arm_settings, bus_config
from katanad.campaign.lock import RobotLock
from katanad.errors import InputError
from katanad.interchange.params import read_parameters, write_parameters
from katanad.kinematics.model import PARAMETER_NAMES
from katanad.plan import load_plan


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("params", help="read, write or restore the arm's stored kinematic model")
    actions = p.add_subparsers(dest="action", required=True)
    read = actions.add_parser("read", help="print the stored model (and save it with --out)")
    read.add_argument("--out", type=Path, help="write it as a parameter YAML")
    for name in ("write", "restore"):
        action = actions.add_parser(name, help=f"{name} a parameter YAML into the arm")
        action.add_argument("file", type=Path, help="parameter YAML with all 23 parameters")
    for action in actions.choices.values():
        action.add_argument(
            "--plan", type=Path, required=True, help="plan whose bus section names the arm"
        )
    p.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    plan = load_plan(args.plan)
    if plan["bus"]["kind"] != "can":
        raise InputError(
            f"{args.plan}: bus.kind: expected can (an in-process emulator keeps nothing); "
            "run `katanad emulate` and point the plan at it over socketcand"
        )
    params = None if args.action == "read" else read_parameters(args.file)
    with RobotLock(plan.robot, plan["bus"]), KatanaArm(bus_config(plan), arm_settings(plan)) as arm:
        if params is not None:
            arm.write_model(params, zlib.crc32(args.file.read_bytes()))
            print(f"{args.action}: {args.file} written, read back and stored in all six nodes")
        model = arm.read_model()
    for name, value in zip(PARAMETER_NAMES, model.params, strict=True):
        print(f"{name:<8}{value:>14.6f}")
    print(
        f"calibration ids: {sorted(set(model.calibration_ids.values()))}, stamps: {sorted(set(model.stamps.values()))}"
    )
    if args.action == "read" and args.out is not None:
        write_parameters(args.out, model.params, {"read_from": plan.robot})
        print(f"written to {args.out}")
    return 0
