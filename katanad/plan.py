"""The campaign plan: a YAML file validated in full before anything connects or moves.

The plan is declared once, below, as typed frozen dataclasses, one per section, whose fields
carry their checks, defaults and meanings; the validator, the defaults and the key reference in
``config/plans/README.md`` (``tests/test_plan.py`` keeps it up to date) all come from them.
Every error names the key path and what was expected, e.g.
``poses.count: expected an integer >= 20, got "abc"``; unknown keys are errors.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any, get_args

import numpy as np

from katanad.calibration.identify import Method
from katanad.drivers.tracker.sampling import SamplingCriteria
from katanad.errors import InputError, clip
from katanad.interchange.yaml_input import read_yaml
from katanad.kinematics.model import PARAMETER_NAMES
from katanad.poses.iso9283 import WorkspaceLimits
from katanad.poses.sequence import Motion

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


def _frozen(value: Any) -> Any:
    """Lists (of lists) as tuples: a plan's values cannot change under the code reading them."""
    if isinstance(value, list | tuple):
        return tuple(_frozen(v) for v in value)
    return value


def _thawed(value: Any) -> Any:
    """Tuples as lists again, for YAML and JSON."""
    if isinstance(value, tuple):
        return [_thawed(v) for v in value]
    return value


def setting(spec: tuple[Checker, str], default: Any, doc: str) -> Any:
    """A field of a plan section: its default, how a given value is checked, what it means."""
    return field(
        default=_frozen(default), metadata={"check": spec[0], "expected": spec[1], "doc": doc}
    )


def keys_of(section: type[Any]) -> list[Key]:
    """The schema ``Key`` of each setting of a section type, in declaration order."""
    return [
        Key(
            f.name,
            f.metadata["check"],
            _thawed(f.default),
            f.metadata["doc"],
            f.metadata["expected"],
        )
        for f in fields(section)
        if "check" in f.metadata
    ]


class Section(Mapping[str, Any]):
    """Base of the typed, frozen plan sections. Read a setting as an attribute
    (``plan.motion.settle_s``). Transitional (issue 11): a section still reads as a mapping
    (``plan["motion"]["settle_s"]``) until every caller reads attributes."""

    def __getitem__(self, name: str) -> Any:
        if name not in self._names():
            raise KeyError(name)
        return getattr(self, name)

    def __iter__(self) -> Iterator[str]:
        return iter(self._names())

    def __len__(self) -> int:
        return len(self._names())

    @classmethod
    def _names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in fields(cls))  # type: ignore[arg-type]

    def document(self) -> dict[str, Any]:
        """The section as a YAML-ready mapping."""
        return {name: _thawed(getattr(self, name)) for name in self._names()}


@dataclass(frozen=True)
class BusPlan(Section):
    """``bus``: which arm, over which bus."""

    kind: str = setting(
        choice("emulator", "can"),
        "emulator",
        "emulator: the built-in arm emulator in-process; can: a real bus",
    )
    interface: str = setting(
        text(),
        "socketcan",
        "python-can interface (socketcan, pcan, kvaser, slcan, socketcand, virtual)",
    )
    channel: str = setting(text(), "can0", "python-can channel")
    bitrate: int = setting(integer(10_000, 1_000_000), 1_000_000, "bit rate, bit/s")
    host: str | None = setting(
        optional_text(), None, "socketcand server host (interface socketcand only)"
    )
    port: int = setting(integer(1, 65535), 29536, "socketcand server port")
    truth: str | None = setting(
        optional_text(), None, "emulator only: truth file (default: the paper's Table 2 arm)"
    )
    speed: float = setting(
        number(0.0, maximum=100.0), 0.0, "emulator only: time factor, 0 = moves complete instantly"
    )
    heartbeat_ms: int = setting(
        integer(10, 10_000), 100, "heartbeat period asked of the nodes; 3 missed = fault"
    )


@dataclass(frozen=True)
class TrackerPlan(Section):
    """``tracker``: where the tracker is and where the robot's base is in its frame."""

    protocol: str = setting(
        choice("ndi", "jsonl"), "ndi", "NDI Combined API (BX) or raw-marker JSON lines"
    )
    host: str = setting(text(), "127.0.0.1", "tracker host")
    port: int = setting(integer(1, 65535), 8765, "tracker port")
    timeout_s: float = setting(
        number(0.0, exclusive=True, maximum=60.0), 2.0, "every socket operation's timeout"
    )
    markers_mm: tuple[tuple[float, float, float], ...] | None = setting(
        markers(),
        None,
        "markers in the tool frame (jsonl); null: the tracker driver's 30 mm circle",
    )
    base_translation_mm: tuple[float, float, float] = setting(
        vector(3, 10_000.0),
        [55.0, 55.0, 201.5],
        "nominal base origin in the tracker frame (paper: structural base offset)",
    )
    base_rotation_deg: tuple[float, float, float] = setting(
        vector(3, 360.0), [0.0, 0.0, 0.0], "rotation vector of the base axes in the tracker frame"
    )


@dataclass(frozen=True)
class PosesPlan(Section):
    """``poses``: which poses are measured."""

    generator: str = setting(
        choice("iso9283-cube", "list", "optimal"), "iso9283-cube", "how the poses are chosen"
    )
    count: int = setting(integer(20, MAX_POSES), 118, "number of measurement poses")
    seed: int = setting(integer(0, _MAX_SEED), 0, "seed of the pose draw")
    file: str | None = setting(optional_text(), None, "generator list: CSV with q1..q5")
    candidates: int = setting(
        integer(20, MAX_CANDIDATES), 1000, "generator optimal: cube candidates to choose from"
    )
    floor_clearance_mm: float = setting(
        number(0.0, maximum=500.0), 50.0, "arm kept this far above the table"
    )
    joint_margin_deg: float = setting(
        number(0.0, maximum=30.0), 5.0, "poses kept this far inside the joint limits"
    )
    min_joint_change_deg: float = setting(
        number(0.0, maximum=30.0), 2.0, "every step changes every joint by at least this"
    )

    def workspace(self) -> WorkspaceLimits:
        """Where poses (and verification targets) may be: the one place this is built."""
        return WorkspaceLimits(
            floor_clearance_mm=self.floor_clearance_mm, joint_margin_deg=self.joint_margin_deg
        )


@dataclass(frozen=True)
class MotionPlan(Section):
    """``motion``: how the arm moves between poses and settles at each."""

    velocity_deg_s: tuple[float, ...] = setting(
        per_joint(0.0, 180.0), 30.0, "profile velocity of the slowest joint"
    )
    acceleration_deg_s2: tuple[float, ...] = setting(
        per_joint(0.0, 720.0), 60.0, "profile acceleration"
    )
    settle_s: float = setting(number(0.0, maximum=60.0), 0.5, "wait after target reached")
    settle_counts: int = setting(
        integer(0, 1000), 2, "encoders must be steady within this many counts"
    )
    move_timeout_s: float = setting(
        number(0.0, exclusive=True, maximum=600.0), 60.0, "a move not reached by then is a fault"
    )
    on_collision: str = setting(
        choice("abort", "skip-pose"),
        "abort",
        "following error: end the campaign (resumable), or reset the drives and skip the pose",
    )

    def profile(self) -> Motion:
        """The profile limits moves are planned with, as the driver runs them: the joint that
        travels furthest moves at the slowest joint's velocity and acceleration, the others are
        scaled to arrive with it."""
        velocity, acceleration = min(self.velocity_deg_s), min(self.acceleration_deg_s2)
        return Motion(np.full(5, velocity), np.full(5, acceleration))


@dataclass(frozen=True)
class SamplingPlan(Section):
    """``sampling``: how the tracker is read at a pose."""

    frames: int = setting(integer(1, 10_000), 20, "tracker frames averaged per pose")
    min_frames: int = setting(
        integer(1, 10_000), 10, "fewer good frames than this: the pose is retried"
    )
    outlier_sigma: float = setting(
        number(0.0, exclusive=True, maximum=100.0),
        6.0,
        "frames beyond this many std from the median are dropped",
    )
    max_std_mm: float = setting(
        number(0.0, exclusive=True, maximum=10.0), 0.05, "a pose whose spread is larger is retried"
    )
    retries: int = setting(integer(0, 20), 2, "re-measurements before a pose is skipped")

    def criteria(self) -> SamplingCriteria:
        """Which frames count at a pose, the same for acquisition and verification."""
        return SamplingCriteria(
            frames=self.frames,
            min_good_fraction=self.min_frames / self.frames,
            outlier_sigmas=self.outlier_sigma,
            timeout_s=max(2.0, 0.2 * self.frames),  # a 20 Hz stream delivers them in 5 % of it
        )


@dataclass(frozen=True)
class CalibrationPlan(Section):
    """``calibration``: how the parameters are identified."""

    method: Method = setting(choice(*get_args(Method)), "lm", "identification method")
    parameters: str | tuple[str, ...] = setting(parameter_set(), "paper", "candidate parameters")
    holdout: float = setting(number(0.0), 0.2, "fraction of poses held out for validation")
    identify_base: bool = setting(boolean(), False, "also identify the tracker-to-base transform")
    reject_outliers: bool = setting(boolean(), False, "drop outlier poses and refit")


@dataclass(frozen=True)
class WriteBackPlan(Section):
    """``write_back``: whether the calibrated model goes into the arm."""

    mode: str = setting(
        choice("off", "dry-run", "apply"),
        "dry-run",
        "apply writes into the arm; dry-run shows the diff",
    )
    min_improvement: float = setting(
        number(0.0, maximum=1.0), 0.5, "held-out |dP| must fall by at least this fraction"
    )


@dataclass(frozen=True)
class VerificationPlan(Section):
    """``verification``: fresh Cartesian targets measured after calibration."""

    enabled: bool = setting(
        boolean(), True, "measure fresh Cartesian targets with the new and old model"
    )
    count: int = setting(integer(1, 1000), 20, "verification targets")
    seed: int = setting(integer(0, _MAX_SEED), 1000, "seed of the verification targets")


@dataclass(frozen=True)
class OutputPlan(Section):
    """``output``: where the campaign's directory is made."""

    directory: str = setting(text(), "out/campaigns", "where campaign directories are created")


@dataclass(frozen=True)
class ZenohPlan(Section):
    """``zenoh``: the campaign's publishing session."""

    enabled: bool = setting(boolean(), True, "publish progress and events")
    mode: str = setting(choice("peer", "client"), "peer", "zenoh session mode")
    listen: tuple[str, ...] = setting(
        endpoints(), [], "endpoints to listen on (loopback by default: none)"
    )
    connect: tuple[str, ...] = setting(
        endpoints(), [], "endpoints to connect to, e.g. tcp/127.0.0.1:7447"
    )
    multicast_scouting: bool = setting(boolean(), False, "off by default; a lab may turn it on")


#: The plan's sections, by the name a plan file gives them.
SECTIONS: dict[str, type[Section]] = {
    "bus": BusPlan,
    "tracker": TrackerPlan,
    "poses": PosesPlan,
    "motion": MotionPlan,
    "sampling": SamplingPlan,
    "calibration": CalibrationPlan,
    "write_back": WriteBackPlan,
    "verification": VerificationPlan,
    "output": OutputPlan,
    "zenoh": ZenohPlan,
}


@dataclass(frozen=True)
class Plan:
    """A validated campaign plan: one typed, frozen object per section, defaults filled in."""

    robot: str = setting(
        robot_id(),
        "katana-emu",
        "robot id: names the Zenoh keys katana/<robot>/... and the recording",
    )
    bus: BusPlan = field(default_factory=BusPlan)
    tracker: TrackerPlan = field(default_factory=TrackerPlan)
    poses: PosesPlan = field(default_factory=PosesPlan)
    motion: MotionPlan = field(default_factory=MotionPlan)
    sampling: SamplingPlan = field(default_factory=SamplingPlan)
    calibration: CalibrationPlan = field(default_factory=CalibrationPlan)
    write_back: WriteBackPlan = field(default_factory=WriteBackPlan)
    verification: VerificationPlan = field(default_factory=VerificationPlan)
    output: OutputPlan = field(default_factory=OutputPlan)
    zenoh: ZenohPlan = field(default_factory=ZenohPlan)

    def __getitem__(self, section: str) -> Any:
        """Transitional (issue 11): ``plan["motion"]`` is ``plan.motion``."""
        if section not in SECTIONS:
            raise KeyError(section)
        return getattr(self, section)

    def document(self) -> dict[str, Any]:
        """The plan as a YAML-ready mapping, valid input again."""
        doc: dict[str, Any] = {"robot": self.robot}
        doc.update({name: getattr(self, name).document() for name in SECTIONS})
        return doc


#: The plan's schema as data: the validator, the defaults and the key reference come from it.
SCHEMA: dict[str, list[Key]] = {"": keys_of(Plan)} | {
    name: keys_of(section) for name, section in SECTIONS.items()
}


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


def typed_sections(
    checked: dict[str, dict[str, Any]], sections: Mapping[str, type[Section]]
) -> dict[str, Any]:
    """The checked values of each section as its typed, frozen object (lists as tuples)."""
    return {
        name: section(**{k: _frozen(v) for k, v in checked[name].items()})
        for name, section in sections.items()
    }


def check_bus(bus: Mapping[str, Any], where: str) -> None:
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
    checked = check_sections(SCHEMA, doc, where)
    plan = Plan(robot=checked[""]["robot"], **typed_sections(checked, SECTIONS))
    _cross_checks(plan, where)
    return plan


def _cross_checks(plan: Plan, where: str) -> None:
    poses, sampling = plan.poses, plan.sampling
    if poses.generator == "list" and not poses.file:
        raise InputError(
            f"{where}: poses.file: expected a CSV path when poses.generator is list, got null"
        )
    if poses.generator == "optimal" and poses.candidates < 2 * poses.count:
        raise InputError(
            f"{where}: poses.candidates: expected at least twice poses.count "
            f"({2 * poses.count}) when poses.generator is optimal, got {poses.candidates}"
        )
    if sampling.min_frames > sampling.frames:
        raise InputError(
            f"{where}: sampling.min_frames: expected at most sampling.frames ({sampling.frames}), "
            f"got {sampling.min_frames}"
        )
    if not 0.0 <= plan.calibration.holdout < 0.9:
        raise InputError(
            f"{where}: calibration.holdout: expected a fraction in [0, 0.9), got {plan.calibration.holdout}"
        )
    check_bus(plan.bus, where)


def load_plan(path: Path) -> Plan:
    """Read and validate a plan file. Input files it names (``bus.truth``, ``poses.file``) are
    found relative to the plan's folder; ``output.directory`` relative to where katanad runs."""
    plan = validate(read_yaml(path), str(path))

    def beside(name: str | None) -> str | None:
        return str((path.parent / name).resolve()) if name else name

    return replace(
        plan,
        bus=replace(plan.bus, truth=beside(plan.bus.truth)),
        poses=replace(plan.poses, file=beside(plan.poses.file)),
    )


def reference() -> str:
    """Markdown reference of every plan key with its default (``config/plans/README.md``)."""
    return reference_table(SCHEMA)
