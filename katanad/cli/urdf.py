"""``katanad urdf PARAMS.yaml --out katana.urdf [--kni-config ARM.cfg]``: the calibrated model as
a URDF for ROS/MoveIt and other URDF readers, joint values in the ROS ``katana_driver``
convention of the arm's KNI configuration."""

from __future__ import annotations

import argparse
from pathlib import Path

from katanad.arm.ros_joints import arm_urdf
from katanad.drivers.kni.config_band import read_config_file
from katanad.errors import InputError
from katanad.interchange.params import check_writable, read_model_file


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("urdf", help="write a parameter file's model as a URDF (katana_description)")
    p.add_argument("parameters", type=Path, help="parameter file (all 23 parameters)")
    p.add_argument("--out", type=Path, required=True, help="the URDF to write")
    p.add_argument(
        "--kni-config",
        type=Path,
        help="the arm's KNI configuration (its [INIT] values; default: the stock Katana 450's)",
    )
    p.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    params, effects = read_model_file(args.parameters)
    # The gate kni-config and write-back use: a URDF is how ROS and MoveIt move the arm, so a
    # model no Katana 450 can have (a2: 1e308) must not become one (issue 27).
    check_writable(params, str(args.parameters))
    if args.kni_config is not None:  # bounded, before the store reads it whole (issue 27)
        read_config_file(args.kni_config, f"--kni-config {args.kni_config}")
    text = arm_urdf(params, f"parameter file {args.parameters.resolve()}", args.kni_config)
    try:
        args.out.write_text(text, encoding="utf-8")
    except OSError as exc:
        raise InputError(f"--out {args.out}: cannot write: {exc.strerror or exc}") from None
    print(f"{args.out}: the URDF of {args.parameters} (joint values as katana_driver publishes)")
    if effects.any():
        print(
            f"{args.out}: geometric only: the file's joint_effects (compliance, backlash) have "
            "no place in a URDF and are left out"
        )
    return 0
