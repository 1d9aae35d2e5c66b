"""The registry of sub-commands: add a module here and it appears in ``katanad --help``."""

from __future__ import annotations

from types import ModuleType

from katanad.cli import (
    abort,
    calibrate,
    check,
    emulate,
    export,
    influence,
    iso9283,
    kni_config,
    params,
    poses,
    run_campaign,
    serve,
    urdf,
    watch,
)

ALL: list[ModuleType] = [run_campaign, calibrate, emulate, export, influence, params, poses, watch]
ALL += [serve, abort, urdf, kni_config, iso9283, check]
