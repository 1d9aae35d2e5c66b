"""What a remote request may do here: the plan a ``control/start`` may run, and the campaign a
``control/abort`` names.

A remote start runs on this service's bus and tracker, for this robot, reading and writing only
under the data directory; paths are confined by their real location (symlinks resolved), since
a symlink under the data directory may point anywhere.
"""

from __future__ import annotations

import json
import os
from dataclasses import replace
from pathlib import Path
from typing import Any

from katanad.arm.backends import planned_joint_limits
from katanad.campaign.poses import listed_poses
from katanad.errors import InputError
from katanad.plan import MAX_POSES, Plan, validate
from katanad.service.config import ServiceConfig


def admit(doc: Any, config: ServiceConfig) -> tuple[Plan, list[str]]:
    """The plan a remote start may run here, with notes on what the service changed in it:
    validated as the CLI validates it, naming this robot, on this service's bus and tracker,
    reading and writing only under the data directory (real paths: a symlink there that leads
    out is refused)."""
    validate(doc, "plan")  # the CLI's checks and texts first
    robot = config.robot
    if not isinstance(doc, dict) or "robot" not in doc:
        # The schema's default robot must not make an empty or partial request a start.
        raise InputError(
            f"plan: robot: missing; a plan started over Zenoh names its robot ({robot})"
        )
    given: dict[str, Any] = dict(doc)
    notes = []
    if given["robot"] != robot:
        raise InputError(
            f"plan: robot: {json.dumps(given['robot'])} is not this service's robot "
            f"{json.dumps(robot)}"
        )
    for section in ("bus", "tracker", "zenoh"):
        if section in given:
            notes.append(f"{section}: the service's own settings are used, the plan's ignored")
    given["bus"] = config.bus.document()
    given["tracker"] = config.tracker.document()
    given["zenoh"] = {"enabled": True}
    plan = validate(given, "plan")
    data = Path(os.path.realpath(config.data_directory))
    if plan.poses.generator == "list":
        plan = _admit_poses_file(plan, data)
    output = confined(data, plan.output.directory)
    if output is None:
        raise InputError(
            f"plan: output.directory: {json.dumps(plan.output.directory)} leaves the "
            f"service's data directory {data}; campaigns are kept under it"
        )
    plan = replace(plan, output=replace(plan.output, directory=str(output)))
    notes.append(f"output.directory: {output}")
    return plan, notes


def _admit_poses_file(plan: Plan, data: Path) -> Plan:
    """``poses.file``, confined like the output, and loaded and checked now (as a campaign
    checks it, not yet ordered: ordering a long list takes seconds, which the campaign's worker
    spends, not the service's loop), so that a bad file is refused before anything moves. Its
    errors quote the file's cells: they are replaced by one that does not, since the reply goes
    to whoever asked."""
    given = str(plan.poses.file)
    where = f"plan: poses.file: {json.dumps(given)}"
    real = confined(data, given)
    if real is None:
        raise InputError(
            f"{where} is outside the service's data directory {data}; "
            "pose lists are read only from under it"
        )
    if not real.is_file():
        raise InputError(f"{where}: no such file under the service's data directory {data}")
    plan = replace(plan, poses=replace(plan.poses, file=str(real)))
    try:
        listed_poses(plan, planned_joint_limits(plan.bus))
    except InputError:
        raise InputError(
            f"{where}: not a usable pose list (a CSV with columns q1..q5 in degrees, at most "
            f"{MAX_POSES} rows, each pose inside the joint limits less poses.joint_margin_deg "
            "and above the table); `katanad poses` on the service's machine says what is wrong"
        ) from None
    return plan


def confined(data: Path, given: str) -> Path | None:
    """The real path ``given`` names (relative to ``data``, or absolute), symlinks resolved; None
    if that is outside ``data``. Real, not lexical: a symlink under ``data`` may point anywhere."""
    real = Path(os.path.realpath(data / given))
    return real if real == data or data in real.parents else None


_ABORT_USAGE = 'send {"campaign_id": "<id>"} or {"campaign_id": "all"}'


def abort_target(text: str) -> str:
    """The campaign an abort request names (an id, or ``all``); InputError unless well-formed."""
    if not text.strip():
        raise InputError(f"abort: no request given; {_ABORT_USAGE}")
    try:
        request = json.loads(text)
    except ValueError:
        raise InputError(f"abort: not JSON; {_ABORT_USAGE}") from None
    except RecursionError:  # "[" * 100000: json nests by recursion (issue 27)
        raise InputError(f"abort: nested too deep to be a request; {_ABORT_USAGE}") from None
    if not isinstance(request, dict):
        raise InputError(f"abort: expected a JSON object; {_ABORT_USAGE}")
    unknown = sorted(str(k) for k in request if k != "campaign_id")
    if unknown:
        raise InputError(f"abort: {unknown[0]}: unknown key (known: campaign_id)")
    target = request.get("campaign_id")
    if not isinstance(target, str) or not target:
        got = "nothing" if target is None else json.dumps(target)[:60]
        raise InputError(f'abort: campaign_id: expected a campaign id or "all", got {got}')
    return target
