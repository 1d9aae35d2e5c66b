"""The service config (``katanad serve --config FILE``), validated in full like a plan.

The ``bus`` and ``tracker`` sections are the plan's own (same keys, same defaults, same error
texts); the service adds ``zenoh`` (listening on loopback by default), ``service`` and
``control``. Every error names the file and the key, e.g.
``katanad.yaml: service.joint_state_hz: expected a number > 0, got 0``; unknown keys are errors.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import yaml
import zenoh

from katanad import plan as plans
from katanad.errors import FaultError, InputError
from katanad.plan import (
    Key,
    Plan,
    _Unexpected,
    boolean,
    choice,
    endpoints,
    key,
    number,
    optional_text,
    text,
)
from katanad.telemetry import session_config

DEFAULT_LISTEN = ["tcp/127.0.0.1:7447"]

SCHEMA: dict[str, list[Key]] = {
    "": [
        key("robot", text(), "katana-emu", "robot id: the Zenoh keys katana/<robot>/..."),
    ],
    "bus": plans.SCHEMA["bus"],
    "tracker": plans.SCHEMA["tracker"],
    "zenoh": [
        key("mode", choice("peer", "client"), "peer", "zenoh session mode"),
        key(
            "listen",
            endpoints(),
            DEFAULT_LISTEN,
            "endpoints to listen on (loopback only by default)",
        ),
        key("connect", endpoints(), [], "endpoints (a router, peers) to connect to"),
        key("multicast_scouting", boolean(), False, "off by default; a lab may turn it on"),
        key(
            "config_file",
            optional_text(),
            None,
            "a Zenoh JSON5 config (TLS, access control) loaded first; the four keys above win",
        ),
    ],
    "service": [
        key(
            "data_directory",
            text(),
            "/var/lib/katanad",
            "campaigns started over Zenoh are kept under this directory, never outside it",
        ),
        key(
            "joint_state_hz",
            number(0.0, exclusive=True),
            10.0,
            "rate of katana/<robot>/state/joints while no campaign runs",
        ),
        key(
            "tracker_pose_hz",
            number(0.0),
            10.0,
            "rate of katana/<robot>/tracker/pose while no campaign runs; 0 = off",
        ),
        key(
            "shutdown_grace_s",
            number(0.0),
            7.0,
            "SIGTERM during a campaign: wait this long for the pose in progress, then quick-stop",
        ),
    ],
    "control": [
        key(
            "enabled",
            boolean(),
            False,
            "declare katana/<robot>/control/start and .../abort (campaigns over Zenoh)",
        ),
    ],
}


class ServiceConfig(dict[str, dict[str, Any]]):
    """A validated config: ``config[section][key]`` with defaults (top level under "")."""

    @property
    def robot(self) -> str:
        return str(self[""]["robot"])

    @property
    def data_directory(self) -> Path:
        return Path(self["service"]["data_directory"])

    @property
    def control_enabled(self) -> bool:
        return bool(self["control"]["enabled"])

    def hardware_plan(self) -> Plan:
        """The config's robot, bus and tracker as a plan, which is what ``connect`` takes."""
        return plans.validate(
            {
                "robot": self.robot,
                "bus": dict(self["bus"]),
                "tracker": dict(self["tracker"]),
                "zenoh": {"enabled": False},
            },
            "service config",
        )


def _show(value: Any) -> str:
    return json.dumps(value) if isinstance(value, str | int | float | bool | None) else repr(value)


def validate(doc: Any, where: str = "service config") -> ServiceConfig:
    """Check a loaded YAML document against ``SCHEMA``; every key gets a value."""
    if doc is None:
        doc = {}
    if not isinstance(doc, Mapping):
        raise InputError(f"{where}: expected a mapping of sections, got {_show(doc)}")
    sections = {s for s in SCHEMA if s}
    top_keys = {k.name for k in SCHEMA[""]}
    unknown = sorted(str(k) for k in doc if k not in sections | top_keys)
    if unknown:
        raise InputError(
            f"{where}: {unknown[0]}: unknown key (sections: {', '.join(sorted(sections))})"
        )
    config = ServiceConfig()
    for section, keys in SCHEMA.items():
        given = doc if section == "" else doc.get(section, {})
        if given is None:
            given = {}
        if not isinstance(given, Mapping):
            raise InputError(f"{where}: {section}: expected a mapping, got {_show(given)}")
        names = {k.name for k in keys}
        if section:
            extra = sorted(str(k) for k in given if k not in names)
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
        config[section] = values
    if config["bus"]["kind"] == "can" and config["bus"]["interface"] == "udp_multicast":
        raise InputError(
            f"{where}: bus.interface: udp_multicast leaves this machine; use socketcand or virtual"
        )
    return config


def load_config(path: Path) -> ServiceConfig:
    """Read and validate a config file; ``bus.truth`` is found relative to the file's folder,
    a relative ``service.data_directory`` relative to where katanad runs."""
    try:
        doc = yaml.safe_load(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise InputError(f"{path}: cannot read: {exc.strerror or exc}") from None
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: not valid YAML: {exc}") from None
    config = validate(doc, str(path))
    if config["bus"]["truth"]:
        config["bus"]["truth"] = str((path.parent / config["bus"]["truth"]).resolve())
    if config["zenoh"]["config_file"]:
        zenoh_file = (path.parent / config["zenoh"]["config_file"]).resolve()
        config["zenoh"]["config_file"] = str(zenoh_file)
        zenoh_config(config["zenoh"], f"{path}: zenoh.config_file")  # refused now, not later
    config["service"]["data_directory"] = str(Path(config["service"]["data_directory"]).absolute())
    return config


def zenoh_config(settings: Mapping[str, Any], where: str = "zenoh.config_file") -> zenoh.Config:
    """The session config: ``config_file`` (if any) with mode, endpoints and scouting set on top,
    so a lab's TLS and access-control settings live in a Zenoh file and cannot widen where the
    service listens behind the service config's back."""
    path = settings.get("config_file")
    if not path:
        return session_config(
            settings["mode"],
            settings["listen"],
            settings["connect"],
            settings["multicast_scouting"],
        )
    try:
        config = zenoh.Config.from_file(str(path))
    except (zenoh.ZError, OSError, ValueError) as exc:
        raise InputError(f"{where}: {path}: not a usable Zenoh config: {exc}") from None
    config.insert_json5("mode", json.dumps(settings["mode"]))
    config.insert_json5("listen/endpoints", json.dumps(list(settings["listen"])))
    config.insert_json5("connect/endpoints", json.dumps(list(settings["connect"])))
    config.insert_json5("scouting/multicast/enabled", json.dumps(settings["multicast_scouting"]))
    return config


def open_zenoh(settings: Mapping[str, Any]) -> zenoh.Session:
    try:
        return zenoh.open(zenoh_config(settings))
    except zenoh.ZError as exc:
        raise FaultError(f"zenoh: cannot open a session: {exc}") from None


def reference() -> str:
    """Markdown reference of every key with its default (``docs/LAB.md``)."""
    lines = ["| key | expected | default | meaning |", "|---|---|---|---|"]
    for section, keys in SCHEMA.items():
        for k in keys:
            path = f"{section}.{k.name}" if section else k.name
            lines.append(f"| `{path}` | {k.expected} | `{json.dumps(k.default)}` | {k.doc} |")
    return "\n".join(lines)
