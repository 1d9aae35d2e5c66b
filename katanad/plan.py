"""The campaign plan: a YAML file validated in full before anything connects or moves.

The schema is declared once, below, as sections of ``Key`` entries; the validator, the defaults
and the key reference in ``config/plans/README.md`` (``katanad plan-keys``) all come from it.
Every error names the key path and what was expected, e.g.
``poses.count: expected an integer >= 20, got "abc"``; unknown keys are errors.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from katanad.errors import InputError, clip
from katanad.interchange.yaml_input import read_yaml
from katanad.kinematics.model import PARAMETER_NAMES

Checker = Callable[[Any], Any]  # returns the normalised value or raises _Unexpected(expected)


class _Unexpected(Exception):  # noqa: N818 - internal signal, never escapes validate()
    def __init__(self, expected: str) -> None:
        super().__init__(expected)
        self.expected = expected


@dataclass(frozen=True)
class Key:
    name: str
    check: Checker
    default: Any
    doc: str
    expected: str


def _show(value: Any) -> str:
    shown = json.dumps(value) if isinstance(value, str | int | float | bool | None) else repr(value)
    return clip(shown)


def _finite_number(v: Any) -> bool:
    return not isinstance(v, bool) and isinstance(v, int | float) and math.isfinite(v)


def integer(minimum: int | None = None, maximum: int | None = None) -> tuple[Checker, str]:
    bounds = " >= " + str(minimum) if minimum is not None else ""
    if maximum is not None:
        bounds = f" in [{minimum}, {maximum}]"
    expected = f"an integer{bounds}"

    def check(v: Any) -> int:
        if isinstance(v, bool) or not isinstance(v, int):
            raise _Unexpected(expected)
        if (minimum is not None and v < minimum) or (maximum is not None and v > maximum):
            raise _Unexpected(expected)
        return v

    return check, expected


def number(
    minimum: float | None = None, exclusive: bool = False, maximum: float | None = None
) -> tuple[Checker, str]:
    """A finite number (``.nan`` and ``.inf`` are YAML numbers too, and never a setting)."""
    low = "" if minimum is None else f"{'>' if exclusive else '>='} {minimum:g}"
    if maximum is None:
        expected = "a finite number" + (f" {low}" if low else "")
    elif minimum is None:
        expected = f"a finite number <= {maximum:g}"
    else:
        opening = "(" if exclusive else "["
        expected = f"a number in {opening}{minimum:g}, {maximum:g}]"

    def check(v: Any) -> float:
        if not _finite_number(v):
            raise _Unexpected(expected)
        if minimum is not None and (v <= minimum if exclusive else v < minimum):
            raise _Unexpected(expected)
        if maximum is not None and v > maximum:
            raise _Unexpected(expected)
        return float(v)

    return check, expected


def choice(*options: str) -> tuple[Checker, str]:
    expected = "one of " + ", ".join(options)

    def check(v: Any) -> str:
        if v not in options:
            raise _Unexpected(expected)
        return str(v)

    return check, expected


def text() -> tuple[Checker, str]:
    def check(v: Any) -> str:
        if not isinstance(v, str) or not v:
            raise _Unexpected("a non-empty string")
        return v

    return check, "a non-empty string"


_ROBOT_ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,63}")


def robot_id() -> tuple[Checker, str]:
    """A robot id is one Zenoh key chunk and part of file names: no ``*``, ``$``, ``/``, ``?``,
    ``#`` or spaces, so ``katana/<robot>/...`` can never be a wildcard that other robots match."""
    expected = "a robot id: 1-64 letters, digits, '.', '_' or '-', starting with a letter or digit"

    def check(v: Any) -> str:
        if not isinstance(v, str) or not _ROBOT_ID.fullmatch(v):
            raise _Unexpected(expected)
        return v

    return check, expected


def optional_text() -> tuple[Checker, str]:
    def check(v: Any) -> str | None:
        if v is not None and (not isinstance(v, str) or not v):
            raise _Unexpected("a non-empty string or null")
        return v

    return check, "a non-empty string or null"


def boolean() -> tuple[Checker, str]:
    def check(v: Any) -> bool:
        if not isinstance(v, bool):
            raise _Unexpected("true or false")
        return v

    return check, "true or false"


def vector(length: int, bound: float) -> tuple[Checker, str]:
    expected = f"a list of {length} numbers within ±{bound:g}"

    def check(v: Any) -> list[float]:
        if not isinstance(v, list) or len(v) != length:
            raise _Unexpected(expected)
        if any(not _finite_number(x) or abs(x) > bound for x in v):
            raise _Unexpected(expected)
        return [float(x) for x in v]

    return check, expected


def per_joint(minimum: float, maximum: float) -> tuple[Checker, str]:
    """A number for all five joints, or a list of five."""
    expected = f"a number in ({minimum:g}, {maximum:g}] or a list of 5 such numbers"

    def check(v: Any) -> list[float]:
        values = v if isinstance(v, list) else [v] * 5
        if len(values) != 5 or any(
            not _finite_number(x) or not minimum < x <= maximum for x in values
        ):
            raise _Unexpected(expected)
        return [float(x) for x in values]

    return check, expected


def markers() -> tuple[Checker, str]:
    expected = "a list of 3 or more points [x, y, z] in mm"

    def check(v: Any) -> list[list[float]]:
        if not isinstance(v, list) or len(v) < 3:
            raise _Unexpected(expected)
        return [vector(3, _MAX_LENGTH_MM)[0](p) for p in v]

    return check, expected


def parameter_set() -> tuple[Checker, str]:
    expected = "paper, all, or a list of parameter names"

    def check(v: Any) -> str | list[str]:
        if v in ("paper", "all"):
            return str(v)
        if isinstance(v, list) and v and all(x in PARAMETER_NAMES for x in v):
            return [str(x) for x in v]
        raise _Unexpected(expected)

    return check, expected


def endpoints() -> tuple[Checker, str]:
    expected = "a list of zenoh endpoints like tcp/127.0.0.1:7447"

    def check(v: Any) -> list[str]:
        if not isinstance(v, list) or not all(isinstance(x, str) and "/" in x for x in v):
            raise _Unexpected(expected)
        return [str(x) for x in v]

    return check, expected


#: Upper bounds on the work a plan can ask for: a campaign of MAX_POSES poses already takes days
#: on a real arm, and choosing among more candidates than this buys nothing measurable.
MAX_POSES = 1000
MAX_CANDIDATES = 5000
_MAX_SEED = 2**32 - 1
_MAX_LENGTH_MM = 1000.0  # marker positions in the tool frame


def key(name: str, spec: tuple[Checker, str], default: Any, doc: str) -> Key:
    return Key(name, spec[0], default, doc, spec[1])


SCHEMA: dict[str, list[Key]] = {
    "": [
        key(
            "robot",
            robot_id(),
            "katana-emu",
            "robot id: names the Zenoh keys katana/<robot>/... and the recording",
        ),
    ],
    "bus": [
        key(
            "kind",
            choice("emulator", "can"),
            "emulator",
            "emulator: the built-in arm emulator in-process; can: a real bus",
        ),
        key(
            "interface",
            text(),
            "socketcan",
            "python-can interface (socketcan, pcan, kvaser, slcan, socketcand, virtual)",
        ),
        key("channel", text(), "can0", "python-can channel"),
        key("bitrate", integer(10_000, 1_000_000), 1_000_000, "bit rate, bit/s"),
        key("host", optional_text(), None, "socketcand server host (interface socketcand only)"),
        key("port", integer(1, 65535), 29536, "socketcand server port"),
        key(
            "truth",
            optional_text(),
            None,
            "emulator only: truth file (default: the paper's Table 2 arm)",
        ),
        key(
            "speed",
            number(0.0, maximum=100.0),
            0.0,
            "emulator only: time factor, 0 = moves complete instantly",
        ),
        key(
            "heartbeat_ms",
            integer(10, 10_000),
            100,
            "heartbeat period asked of the nodes; 3 missed = fault",
        ),
    ],
    "tracker": [
        key(
            "protocol",
            choice("ndi", "jsonl"),
            "ndi",
            "NDI Combined API (BX) or raw-marker JSON lines",
        ),
        key("host", text(), "127.0.0.1", "tracker host"),
        key("port", integer(1, 65535), 8765, "tracker port"),
        key(
            "timeout_s",
            number(0.0, exclusive=True, maximum=60.0),
            2.0,
            "every socket operation's timeout",
        ),
        key(
            "markers_mm",
            markers(),
            None,
            "markers in the tool frame (jsonl); null: the tracker driver's 30 mm circle",
        ),
        key(
            "base_translation_mm",
            vector(3, 10_000.0),
            [55.0, 55.0, 201.5],
            "nominal base origin in the tracker frame (paper: structural base offset)",
        ),
        key(
            "base_rotation_deg",
            vector(3, 360.0),
            [0.0, 0.0, 0.0],
            "rotation vector of the base axes in the tracker frame",
        ),
    ],
    "poses": [
        key(
            "generator",
            choice("iso9283-cube", "list", "optimal"),
            "iso9283-cube",
            "how the poses are chosen",
        ),
        key("count", integer(20, MAX_POSES), 118, "number of measurement poses"),
        key("seed", integer(0, _MAX_SEED), 0, "seed of the pose draw"),
        key("file", optional_text(), None, "generator list: CSV with q1..q5"),
        key(
            "candidates",
            integer(20, MAX_CANDIDATES),
            1000,
            "generator optimal: cube candidates to choose from",
        ),
        key(
            "floor_clearance_mm",
            number(0.0, maximum=500.0),
            50.0,
            "arm kept this far above the table",
        ),
        key(
            "joint_margin_deg",
            number(0.0, maximum=30.0),
            5.0,
            "poses kept this far inside the joint limits",
        ),
        key(
            "min_joint_change_deg",
            number(0.0, maximum=30.0),
            2.0,
            "every step changes every joint by at least this",
        ),
    ],
    "motion": [
        key("velocity_deg_s", per_joint(0.0, 180.0), 30.0, "profile velocity of the slowest joint"),
        key("acceleration_deg_s2", per_joint(0.0, 720.0), 60.0, "profile acceleration"),
        key("settle_s", number(0.0, maximum=60.0), 0.5, "wait after target reached"),
        key(
            "settle_counts", integer(0, 1000), 2, "encoders must be steady within this many counts"
        ),
        key(
            "move_timeout_s",
            number(0.0, exclusive=True, maximum=600.0),
            60.0,
            "a move not reached by then is a fault",
        ),
        key(
            "on_collision",
            choice("abort", "skip-pose"),
            "abort",
            "following error: end the campaign (resumable), or reset the drives and skip the pose",
        ),
    ],
    "sampling": [
        key("frames", integer(1, 10_000), 20, "tracker frames averaged per pose"),
        key(
            "min_frames", integer(1, 10_000), 10, "fewer good frames than this: the pose is retried"
        ),
        key(
            "outlier_sigma",
            number(0.0, exclusive=True, maximum=100.0),
            6.0,
            "frames beyond this many std from the median are dropped",
        ),
        key(
            "max_std_mm",
            number(0.0, exclusive=True, maximum=10.0),
            0.05,
            "a pose whose spread is larger is retried",
        ),
        key("retries", integer(0, 20), 2, "re-measurements before a pose is skipped"),
    ],
    "calibration": [
        key("method", choice("lm", "standard", "influence"), "lm", "identification method"),
        key("parameters", parameter_set(), "paper", "candidate parameters"),
        key("holdout", number(0.0), 0.2, "fraction of poses held out for validation"),
        key("identify_base", boolean(), False, "also identify the tracker-to-base transform"),
        key("reject_outliers", boolean(), False, "drop outlier poses and refit"),
    ],
    "write_back": [
        key(
            "mode",
            choice("off", "dry-run", "apply"),
            "dry-run",
            "apply writes into the arm; dry-run shows the diff",
        ),
        key(
            "min_improvement",
            number(0.0, maximum=1.0),
            0.5,
            "held-out |dP| must fall by at least this fraction",
        ),
    ],
    "verification": [
        key(
            "enabled", boolean(), True, "measure fresh Cartesian targets with the new and old model"
        ),
        key("count", integer(1, 1000), 20, "verification targets"),
        key("seed", integer(0, _MAX_SEED), 1000, "seed of the verification targets"),
    ],
    "output": [
        key("directory", text(), "out/campaigns", "where campaign directories are created"),
    ],
    "zenoh": [
        key("enabled", boolean(), True, "publish progress and events"),
        key("mode", choice("peer", "client"), "peer", "zenoh session mode"),
        key("listen", endpoints(), [], "endpoints to listen on (loopback by default: none)"),
        key("connect", endpoints(), [], "endpoints to connect to, e.g. tcp/127.0.0.1:7447"),
        key("multicast_scouting", boolean(), False, "off by default; a lab may turn it on"),
    ],
}


class Plan(dict[str, dict[str, Any]]):
    """A validated plan: ``plan[section][key]`` with defaults filled in (top level under "")."""

    @property
    def robot(self) -> str:
        return str(self[""]["robot"])

    def document(self) -> dict[str, Any]:
        """The plan as a YAML-ready mapping (top-level keys unnested), valid input again."""
        doc: dict[str, Any] = dict(self[""])
        doc.update({section: dict(values) for section, values in self.items() if section})
        return doc


Schema = dict[str, list[Key]]


def check_sections(schema: Schema, doc: Any, where: str) -> dict[str, dict[str, Any]]:
    """Check a loaded YAML document against a schema of sections (top-level keys under "");
    every key gets its value or default. Shared by plans and the service config."""
    if doc is None:
        doc = {}
    if not isinstance(doc, dict):
        raise InputError(f"{where}: expected a mapping of sections, got {_show(doc)}")
    sections = {s for s in schema if s}
    top_keys = {k.name for k in schema.get("", [])}
    unknown = sorted(str(k) for k in doc if k not in sections | top_keys)
    if unknown:
        raise InputError(
            f"{where}: {unknown[0]}: unknown key (sections: {', '.join(sorted(sections))})"
        )
    checked: dict[str, dict[str, Any]] = {}
    for section, keys in schema.items():
        given = doc if section == "" else doc.get(section, {})
        if given is None:
            given = {}
        if not isinstance(given, dict):
            raise InputError(f"{where}: {section}: expected a mapping, got {_show(given)}")
        names = {k.name for k in keys}
        extra = sorted(str(k) for k in given if k not in names) if section else []
        if extra:
            raise InputError(
                f"{where}: {section}.{extra[0]}: unknown key (known: {', '.join(sorted(names))})"
            )
        values: dict[str, Any] = {}
        for k in keys:
            path = f"{section}.{k.name}" if section else k.name
            value = given.get(k.name, k.default)
            try:
                values[k.name] = (
                    k.check(value) if value is not None or k.default is not None else None
                )
            except _Unexpected as bad:
                raise InputError(
                    f"{where}: {path}: expected {bad.expected}, got {_show(value)}"
                ) from None
        checked[section] = values
    return checked


def check_bus(bus: dict[str, Any], where: str) -> None:
    """The network rule, for every config that names a bus."""
    if bus["kind"] == "can" and bus["interface"] == "udp_multicast":
        raise InputError(
            f"{where}: bus.interface: udp_multicast leaves this machine; use socketcand or virtual"
        )


def reference_table(schema: Schema) -> str:
    """Markdown reference of every key of a schema with its default."""
    lines = ["| key | expected | default | meaning |", "|---|---|---|---|"]
    for section, keys in schema.items():
        for k in keys:
            path = f"{section}.{k.name}" if section else k.name
            lines.append(f"| `{path}` | {k.expected} | `{json.dumps(k.default)}` | {k.doc} |")
    return "\n".join(lines)


def validate(doc: Any, where: str = "plan") -> Plan:
    """Check a loaded plan document against ``SCHEMA``; every key gets a value."""
    plan = Plan(check_sections(SCHEMA, doc, where))
    _cross_checks(plan, where)
    return plan


def _cross_checks(plan: Plan, where: str) -> None:
    poses, sampling = plan["poses"], plan["sampling"]
    if poses["generator"] == "list" and not poses["file"]:
        raise InputError(
            f"{where}: poses.file: expected a CSV path when poses.generator is list, got null"
        )
    if poses["generator"] == "optimal" and poses["candidates"] < 2 * poses["count"]:
        raise InputError(
            f"{where}: poses.candidates: expected at least twice poses.count "
            f"({2 * poses['count']}) when poses.generator is optimal, got {poses['candidates']}"
        )
    if sampling["min_frames"] > sampling["frames"]:
        raise InputError(
            f"{where}: sampling.min_frames: expected at most sampling.frames ({sampling['frames']}), "
            f"got {sampling['min_frames']}"
        )
    if not 0.0 <= plan["calibration"]["holdout"] < 0.9:
        raise InputError(
            f"{where}: calibration.holdout: expected a fraction in [0, 0.9), got {plan['calibration']['holdout']}"
        )
    check_bus(plan["bus"], where)


def load_plan(path: Path) -> Plan:
    """Read and validate a plan file. Input files it names (``bus.truth``, ``poses.file``) are
    found relative to the plan's folder; ``output.directory`` relative to where katanad runs."""
    plan = validate(read_yaml(path), str(path))
    for section, name in (("bus", "truth"), ("poses", "file")):
        if plan[section][name]:
            plan[section][name] = str((path.parent / plan[section][name]).resolve())
    return plan


def reference() -> str:
    """Markdown reference of every plan key with its default (``config/plans/README.md``)."""
    return reference_table(SCHEMA)
