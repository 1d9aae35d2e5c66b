"""The service config (``katanad serve --config FILE``), validated in full like a plan.

The ``bus`` and ``tracker`` sections are the plan's own (same keys, same defaults, same error
texts); the service adds ``zenoh`` (listening on loopback by default), ``service`` and
``control``. Every error names the file and the key, e.g.
``katanad.yaml: service.joint_state_hz: expected a number > 0, got 0``; unknown keys are errors.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from katanad import plan as plans
from katanad.interchange.yaml_input import read_yaml
from katanad.plan import (
    Key,
    Plan,
    boolean,
    choice,
    endpoints,
    key,
    number,
    optional_text,
    robot_id,
    text,
)
from katanad.telemetry import zenoh_config

DEFAULT_LISTEN = ["tcp/127.0.0.1:7447"]

SCHEMA: dict[str, list[Key]] = {
    "": [
        key("robot", robot_id(), "katana-emu", "robot id: the Zenoh keys katana/<robot>/..."),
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
            number(0.0, exclusive=True, maximum=1000.0),
            10.0,
            "rate of katana/<robot>/state/joints while no campaign runs",
        ),
        key(
            "tracker_pose_hz",
            number(0.0, maximum=1000.0),
            10.0,
            "rate of katana/<robot>/tracker/pose while no campaign runs; 0 = off",
        ),
        key(
            "shutdown_grace_s",
            number(0.0, maximum=60.0),
            1.5,
            "SIGTERM during a campaign: the campaign halts the arm at once; wait this long for it "
            "to close its recording, then quick-stop from the service regardless",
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


def validate(doc: Any, where: str = "service config") -> ServiceConfig:
    """Check a loaded YAML document against ``SCHEMA``; every key gets a value."""
    config = ServiceConfig(plans.check_sections(SCHEMA, doc, where))
    plans.check_bus(config["bus"], where)
    return config


def load_config(path: Path) -> ServiceConfig:
    """Read and validate a config file; ``bus.truth`` is found relative to the file's folder,
    a relative ``service.data_directory`` relative to where katanad runs."""
    config = validate(read_yaml(path), str(path))
    if config["bus"]["truth"]:
        config["bus"]["truth"] = str((path.parent / config["bus"]["truth"]).resolve())
    if config["zenoh"]["config_file"]:
        zenoh_file = (path.parent / config["zenoh"]["config_file"]).resolve()
        config["zenoh"]["config_file"] = str(zenoh_file)
        zenoh_config(config["zenoh"], f"{path}: zenoh.config_file")  # refused now, not later
    config["service"]["data_directory"] = str(Path(config["service"]["data_directory"]).absolute())
    return config


def reference() -> str:
    """Markdown reference of every key with its default (``docs/LAB.md``)."""
    return plans.reference_table(SCHEMA)
