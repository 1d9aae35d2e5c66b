"""The service config (``katanad serve --config FILE``), validated in full like a plan.

The ``bus`` and ``tracker`` sections are the plan's own (same keys, same defaults, same error
texts); the service adds ``zenoh`` (listening on loopback by default), ``service`` and
``control``. Every error names the file and the key, e.g.
``katanad.yaml: service.joint_state_hz: expected a number > 0, got 0``; unknown keys are errors.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from katanad import plan as plans
from katanad import plan_tracker
from katanad.errors import InputError
from katanad.interchange.yaml_input import read_yaml
from katanad.plan import BusPlan, Plan, TrackerPlan, ZenohPlan
from katanad.plan_rules import check_bus
from katanad.settings import (
    Key,
    Section,
    boolean,
    check_sections,
    choice,
    endpoints,
    integer,
    keys_of,
    number,
    optional_text,
    reference_table,
    robot_id,
    setting,
    text,
    typed_sections,
)
from katanad.telemetry import zenoh_config

DEFAULT_LISTEN = ["tcp/127.0.0.1:7447"]


@dataclass(frozen=True)
class ServiceZenoh(Section):
    """``zenoh``: the service's session (listening on loopback by default)."""

    mode: str = setting(choice("peer", "client"), "peer", "zenoh session mode")
    listen: tuple[str, ...] = setting(
        endpoints(), DEFAULT_LISTEN, "endpoints to listen on (loopback only by default)"
    )
    connect: tuple[str, ...] = setting(endpoints(), [], "endpoints (a router, peers) to connect to")
    multicast_scouting: bool = setting(boolean(), False, "off by default; a lab may turn it on")
    config_file: str | None = setting(
        optional_text(),
        None,
        "a Zenoh JSON5 config (TLS, access control) loaded first; the four keys above win",
    )


@dataclass(frozen=True)
class ServiceSettings(Section):
    """``service``: where remote campaigns are kept, how often the idle state is published."""

    data_directory: str = setting(
        text(),
        "/var/lib/katanad",
        "campaigns started over Zenoh are kept under this directory, never outside it",
    )
    joint_state_hz: float = setting(
        number(0.0, exclusive=True, maximum=1000.0),
        10.0,
        "rate of katana/<robot>/state/joints while no campaign runs",
    )
    tracker_pose_hz: float = setting(
        number(0.0, maximum=1000.0),
        10.0,
        "rate of katana/<robot>/tracker/pose while no campaign runs; 0 = off",
    )
    shutdown_grace_s: float = setting(
        number(0.0, maximum=60.0),
        1.5,
        "SIGTERM during a campaign: the campaign halts the arm at once; wait this long for it "
        "to close its recording, then quick-stop from the service regardless",
    )


@dataclass(frozen=True)
class ControlSettings(Section):
    """``control``: whether campaigns may be started and aborted over Zenoh."""

    enabled: bool = setting(
        boolean(),
        False,
        "declare katana/<robot>/control/start, .../check and .../abort (campaigns over Zenoh)",
    )


@dataclass(frozen=True)
class LiveSettings(Section):
    """``live``: the Foxglove WebSocket live view (README, "Live view"), off by default."""

    enabled: bool = setting(
        boolean(), False, "serve the arm, the tracker and campaigns to Foxglove / Lichtblick"
    )
    host: str = setting(text(), "127.0.0.1", "where the live view listens (loopback by default)")
    port: int = setting(integer(0, 65535), 8765, "its WebSocket port (0: any free one)")
    max_clients: int = setting(integer(1, 64), 4, "clients at once; the next is refused (503)")
    assets: str | None = setting(
        optional_text(),
        None,
        "a ROS share directory holding katana_description: the meshes served to clients "
        "(relative to the config file)",
    )


#: The config's sections: the plan's own ``bus`` and ``tracker`` (same keys, defaults, texts).
SECTIONS: dict[str, type[Section]] = {
    "bus": BusPlan,
    "tracker": TrackerPlan,
    "zenoh": ServiceZenoh,
    "service": ServiceSettings,
    "control": ControlSettings,
    "live": LiveSettings,
}


@dataclass(frozen=True)
class ServiceConfig:
    """A validated service config: one typed, frozen object per section, defaults filled in."""

    robot: str = setting(robot_id(), "katana-emu", "robot id: the Zenoh keys katana/<robot>/...")
    bus: BusPlan = field(default_factory=BusPlan)
    tracker: TrackerPlan = field(default_factory=TrackerPlan)
    zenoh: ServiceZenoh = field(default_factory=ServiceZenoh)
    service: ServiceSettings = field(default_factory=ServiceSettings)
    control: ControlSettings = field(default_factory=ControlSettings)
    live: LiveSettings = field(default_factory=LiveSettings)

    @property
    def data_directory(self) -> Path:
        return Path(self.service.data_directory)

    @property
    def control_enabled(self) -> bool:
        return self.control.enabled

    def hardware_plan(self) -> Plan:
        """The config's robot, bus and tracker as a plan, which is what ``connect`` takes."""
        return Plan(
            robot=self.robot, bus=self.bus, tracker=self.tracker, zenoh=ZenohPlan(enabled=False)
        )


SCHEMA: dict[str, list[Key]] = {"": keys_of(ServiceConfig)} | {
    name: keys_of(section) for name, section in SECTIONS.items()
}


def validate(doc: Any, where: str = "service config") -> ServiceConfig:
    """Check a loaded YAML document against ``SCHEMA``; every key gets a value."""
    checked = check_sections(SCHEMA, doc, where)
    config = ServiceConfig(robot=checked[""]["robot"], **typed_sections(checked, SECTIONS))
    check_bus(config.bus, where)
    return config


def load_config(path: Path) -> ServiceConfig:
    """Read and validate a config file; the files ``bus`` names are found relative to the
    file's folder, a relative ``service.data_directory`` relative to where katanad runs."""
    config = validate(read_yaml(path), str(path))
    config = replace(config, bus=plans.bus_files_beside(config.bus, path.parent))
    config = replace(config, tracker=plan_tracker.definitions_beside(config.tracker, path.parent))
    # Definitions the service cannot read, or a tool it does not define, are refused at start.
    plan_tracker.check_tool_choice(config.tracker, str(path))
    plan_tracker.read_definitions(config.tracker, str(path))
    if config.zenoh.config_file:
        zenoh_file = str((path.parent / config.zenoh.config_file).resolve())
        config = replace(config, zenoh=replace(config.zenoh, config_file=zenoh_file))
        # A config file Zenoh cannot use is refused now, not when the service opens its session.
        zenoh_config(config.zenoh, zenoh_file, f"{path}: zenoh.config_file")
    if config.live.assets is not None:
        assets = path.parent / config.live.assets
        if not assets.is_dir():  # refused at start, not when the live view opens
            raise InputError(f"{path}: live.assets: {assets} is not a directory")
        config = replace(config, live=replace(config.live, assets=str(assets.absolute())))
    data = str(Path(config.service.data_directory).absolute())
    return replace(config, service=replace(config.service, data_directory=data))


def reference() -> str:
    """Markdown reference of every key with its default (``docs/LAB.md``)."""
    return reference_table(SCHEMA)
