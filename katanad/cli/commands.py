"""The registry of sub-commands: add a module here and it appears in ``katanad --help``."""

from __future__ import annotations

from types import ModuleType

from katanad.cli import calibrate, emulate, export, influence, params, poses, run_campaign, watch

ALL: list[ModuleType] = [run_campaign, calibrate, emulate, export, influence, params, poses, watch]
