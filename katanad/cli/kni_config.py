"""``katanad kni-config PARAMS.yaml --base ARM.cfg --out NEW.cfg``: the arm's KNI configuration
with a parameter file's joint zeros and segment lengths written in, every other byte unchanged:
for arms whose controller katanad does not drive. ``ARM.cfg`` must be the configuration the
calibration's joint angles were counted from."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from katanad.arm.kni_store import KniStore
from katanad.drivers.kni.config_band import read_config_file
from katanad.errors import InputError
from katanad.interchange.params import check_writable, read_model_file


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "kni-config", help="write a parameter file's joint zeros and segments into a KNI config"
    )
    p.add_argument("parameters", type=Path, help="parameter file (all 23 parameters)")
    p.add_argument("--base", type=Path, required=True, help="the arm's KNI configuration")
    p.add_argument("--out", type=Path, required=True, help="the new configuration to write")
    p.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    params, effects = read_model_file(args.parameters)
    check_writable(params, str(args.parameters))  # the same gate as anything bound for an arm
    # Bounded: a missing file, a directory, a symlink loop, a FIFO or a device is refused
    # naming --base, at once (issue 27).
    data = read_config_file(args.base, f"--base {args.base}")
    _refuse_the_base(args.out, args.base)
    # The base configuration as katanad reads it: with its model file beside it, if katanad
    # wrote it, so the joint zeros it already holds are not counted again.
    store = KniStore(args.base)
    new = store.rewritten(data, params, store.read().base_angle_offsets_deg)
    try:
        args.out.write_bytes(new)
    except OSError as exc:
        raise InputError(f"--out {args.out}: cannot write: {exc.strerror or exc}") from None
    print(f"{args.out}: {args.base} with the joint zeros and segment1..3 of {args.parameters}")
    if effects.any():
        print(
            f"{args.out}: the file's joint_effects (compliance, backlash) have no place in a KNI "
            "configuration and are left out"
        )
    return 0


def _refuse_the_base(out: Path, base: Path) -> None:
    """Refuse an ``--out`` that is the base file itself: compared as files (device and inode),
    not as paths, since a hard link or a symlink to the base is another path to the same bytes,
    and writing it would overwrite the base (issue 27)."""
    try:
        written = os.stat(out)
    except FileNotFoundError:
        return  # a new file (or a dangling symlink, which makes one)
    except OSError as exc:
        raise InputError(f"--out {out}: cannot write: {exc.strerror or exc}") from None
    read = os.stat(base)  # it was just read: a failure here is a fault, not bad input
    if (written.st_dev, written.st_ino) != (read.st_dev, read.st_ino):
        return
    if os.path.realpath(out) == os.path.realpath(base):
        how = "a symlink to it" if out.is_symlink() else "the same path"
    else:
        how = "a hard link to it"
    raise InputError(f"--out {out}: the same file as --base {base} ({how}); write a new one")
