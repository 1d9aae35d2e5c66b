"""``--live [HOST:]PORT``: the live view for one run, started and closed by its command."""

from __future__ import annotations

import argparse
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from katanad.errors import InputError
from katanad.telemetry import TelemetrySink

if TYPE_CHECKING:
    from katanad.live.server import LiveServer
    from katanad.live.view import LiveView
    from katanad.plan import Plan

#: Clients a live view admits at once unless configured otherwise.
DEFAULT_MAX_CLIENTS = 4
DEFAULT_HOST = "127.0.0.1"


def parse_address(text: str, where: str = "--live") -> tuple[str, int]:
    """``PORT`` (on loopback) or ``HOST:PORT``."""
    host, _, port = text.rpartition(":")
    try:
        number = int(port)
    except ValueError:
        number = -1
    if not 0 <= number <= 65535:
        raise InputError(f"{where} {text}: expected [HOST:]PORT, PORT 0..65535")
    return (host.strip("[]") or DEFAULT_HOST), number


def add_live_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--live",
        metavar="[HOST:]PORT",
        help="serve the campaign to Foxglove / Lichtblick over WebSocket while it runs "
        "(loopback unless HOST is given; README, 'Live view')",
    )
    parser.add_argument(
        "--live-assets",
        metavar="DIR",
        type=Path,
        help="with --live: a ROS share directory holding katana_description, whose meshes "
        "the live view serves to its clients",
    )


@dataclass
class Live:
    """A live view for one run (``server`` None: none was asked for); ``close()`` in
    ``finally``."""

    server: LiveServer | None = None
    sinks: tuple[TelemetrySink, ...] = field(default_factory=tuple)
    view: LiveView | None = None

    def close(self) -> None:
        if self.server is not None:
            self.server.close()
            self.server = None


def open_live(
    address: str | None,
    plan: Plan,
    assets: Path | None = None,
    echo: Callable[[str], None] = print,
) -> Live:
    """The live view of ``plan``'s campaign on ``address`` (None: no live view), serving the
    meshes under ``assets``."""
    if address is None:
        if assets is not None:
            raise InputError(f"--live-assets {assets}: only with --live")
        return Live()
    host, port = parse_address(address)
    return start_live(host, port, plan, DEFAULT_MAX_CLIENTS, echo, assets, "--live-assets")


def start_live(
    host: str,
    port: int,
    plan: Plan,
    max_clients: int = DEFAULT_MAX_CLIENTS,
    echo: Callable[[str], None] = print,
    assets: Path | None = None,
    assets_key: str = "live.assets",
) -> Live:
    """The live view of the arm and tracker of ``plan`` on ``host:port``, serving the meshes
    under ``assets`` (a ROS share directory; ``assets_key`` names where it was given)."""
    from katanad.campaign.hardware import base_transform
    from katanad.recording.scene import kni_config_of, viewer_source

    try:
        from katanad.live.server import LiveServer
        from katanad.live.view import LiveView
    except ImportError as exc:
        raise InputError(f"--live: the live view needs foxglove-sdk ({exc})") from None

    from katanad.live.assets import MeshAssets

    meshes = MeshAssets(assets, assets_key)  # a wrong directory is refused before listening
    source = viewer_source(plan)
    server = LiveServer(host, port, max_clients, name=source, assets=meshes)
    try:
        view = LiveView(server, kni_config_of(plan), base_transform(plan), source)
    except BaseException:
        server.close()
        raise
    shown = f"[{host}]" if ":" in host else host
    echo(f"live view: ws://{shown}:{server.port} (Foxglove or Lichtblick: open connection)")
    echo(meshes.summary())
    return Live(server, (view,), view)
