"""``katanad params read|write|restore``: the kinematic model stored in the arm's nodes: the
23 parameters and, where a calibration identified them, the joint effects (a parameter file's
``joint_effects`` section; a file without one is a geometric model, and writing it clears the
effects the arm held).

The bus is the one a plan names (``--plan``), opened through the arm backends; no command here
enables a drive (reading and writing the model needs none). ``write`` and ``restore`` use the
driver's all-or-nothing write (read back, store, roll back on any failure). ``restore`` is
``write`` of a backup, e.g. the ``params-before.yaml`` every campaign leaves in its directory.

Before anything is written the file must pass ``check_writable`` (REAL32 range, plausibility
band), and the set the arm holds is saved next to the file (``FILE.before-<time>.yaml``), so
whatever happens, the message names the exact ``katanad params restore`` command that puts it
back. SIGINT and SIGTERM stop the write between two nodes and roll it back; a write that does not
complete exits 1 and says whether the arm holds the old, the new or a mixed set. ``read`` of an
arm whose nodes hold different sets warns and exits 1.
"""

from __future__ import annotations

import argparse
import itertools
import shlex
import signal
import sys
import time
import zlib
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from types import FrameType

from katanad.arm.backends import arm_for, check_model_writable
from katanad.arm.interface import StoredModel
from katanad.campaign.hardware import arm_settings
from katanad.campaign.lock import RobotLock
from katanad.drivers.errors import ModelWriteError
from katanad.errors import EXIT_FAULT, EXIT_OK, InputError
from katanad.interchange.params import check_writable, read_model_file, write_parameters
from katanad.kinematics.model import EFFECT_NAMES, PARAMETER_NAMES
from katanad.plan import Plan, load_plan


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


def restore_command(backup: Path, plan: Path) -> str:
    """The command line that writes ``backup`` back into the arm of ``plan``."""
    return f"katanad params restore {shlex.quote(str(backup))} --plan {shlex.quote(str(plan))}"


def run(args: argparse.Namespace) -> int:
    plan = load_plan(args.plan)
    if plan.bus.kind == "emulator":
        raise InputError(
            f"{args.plan}: bus.kind: expected can or kni (an in-process emulator keeps "
            "nothing); run `katanad emulate` and point the plan at it over socketcand or KNI"
        )
    if args.action == "read":
        return _read(args, plan)
    return _write(args, plan)


def _read(args: argparse.Namespace, plan: Plan) -> int:
    with RobotLock(plan.robot, plan.bus), arm_for(plan.bus, arm_settings(plan)) as arm:
        model = arm.model  # read as the connection opened
    _print_model(model)
    mixed = model.mixed()
    if args.out is not None:
        source = {"read_from": plan.robot} | ({"mixed": mixed} if mixed else {})
        write_parameters(args.out, model.params, source, model.effects)
        print(f"written to {args.out}")
    if mixed:
        print(
            f"katanad params read: the arm holds a mixed parameter set: {mixed}; put a known set "
            f"back with: {restore_command(Path('FILE'), args.plan)} (e.g. a campaign's "
            "params-before.yaml)",
            file=sys.stderr,
        )
        return EXIT_FAULT
    return EXIT_OK


def _write(args: argparse.Namespace, plan: Plan) -> int:
    params, effects = read_model_file(args.file)
    check_writable(params, str(args.file), effects)
    check_model_writable(plan.bus)  # before connecting: a KNI arm's files, their directory
    command = f"katanad params {args.action}"
    received: list[int] = []
    with (
        _signals_recorded(received),
        RobotLock(plan.robot, plan.bus),
        arm_for(plan.bus, arm_settings(plan)) as arm,
    ):
        # Nothing goes to stdout before the write: a reader gone early (`| head`) must not end
        # the command before it wrote, with exit 0.
        held = arm.model
        backup = _save_backup(args.file, held, plan.robot)
        try:
            model = arm.write_model(
                params,
                zlib.crc32(args.file.read_bytes()),
                should_stop=lambda: bool(received),
                effects=effects,
            )
        except ModelWriteError as exc:
            why = f"{signal.Signals(received[0]).name}: " if received else ""
            print(f"{command}: {why}{exc}", file=sys.stderr)
            if exc.outcome.unchanged:
                print(
                    f"{command}: the arm holds the set it held before, saved in {backup}",
                    file=sys.stderr,
                )
            else:
                print(
                    f"{command}: to put back the set the arm held before: "
                    f"{restore_command(backup, args.plan)}",
                    file=sys.stderr,
                )
            return EXIT_FAULT
    print(f"{args.action}: {args.file} written, read back and stored {_where_kept(plan)}")
    print(f"the set the arm held before is saved in {backup}")
    if held.effects.any() and not effects.any():
        print(f"the arm's joint effects were cleared ({args.file} has none); they are in {backup}")
    if received:
        print(f"{command}: {signal.Signals(received[0]).name} came after the write completed")
    _print_model(model)
    return EXIT_OK


@contextmanager
def _signals_recorded(received: list[int]) -> Iterator[None]:
    """While the arm is written, SIGINT and SIGTERM are only recorded: the write stops at its next
    step and rolls back, and no further signal can cut the rollback short half-way."""

    def record(signum: int, _frame: FrameType | None) -> None:
        received.append(signum)

    previous = {sig: signal.signal(sig, record) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def _save_backup(file: Path, model: StoredModel, robot: str) -> Path:
    """Save the set the arm holds as ``FILE.before-<time>[-N].yaml`` (never over an older one)."""
    stamp = time.strftime("%Y%m%d-%H%M%S")
    for n in itertools.count(1):
        backup = file.with_name(f"{file.stem}.before-{stamp}{'' if n == 1 else f'-{n}'}.yaml")
        if not backup.exists():
            break
    source = {"read_from": robot, "before_writing": str(file)}
    mixed = model.mixed()
    try:
        write_parameters(
            backup, model.params, source | ({"mixed": mixed} if mixed else {}), model.effects
        )
    except InputError as exc:
        raise InputError(
            f"{exc}; the arm's current set is saved there before it is overwritten: nothing written"
        ) from None
    return backup


def _where_kept(plan: Plan) -> str:
    if plan.bus.kind == "kni":
        return f"in the KNI configuration {plan.bus.config} and its model file"
    return "in all six nodes"


def _print_model(model: StoredModel) -> None:
    for name, value in zip(PARAMETER_NAMES, model.params, strict=True):
        print(f"{name:<8}{value:>14.6f}")
    if model.effects.any():
        for name, value in zip(EFFECT_NAMES, model.effects, strict=True):
            unit = "deg/N·m" if name.startswith("compliance") else "deg"
            print(f"{name:<12}{value:>10.6f} {unit}")
    elif model.effects_supported:
        print("joint effects: none (a geometric model)")
    else:
        print("joint effects: none (this arm's nodes have no place for them)")
    print(
        f"calibration ids: {sorted(set(model.calibration_ids.values()))}, "
        f"stamps: {sorted(set(model.stamps.values()))}"
    )
