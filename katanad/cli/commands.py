"""The registry of sub-commands: add a module here and it appears in ``katanad --help``."""

from __future__ import annotations

from types import ModuleType

from katanad.cli import (
    abort,
    calibrate,
    emulate,
    export,
    influence,
    params,
    poses,
    run_campaign,
    serve,
    watch,
)

ALL: list[ModuleType] = [run_campaign, calibrate, emulate, export, influence, params, poses, watch]
ALL += [serve, abort]
