"""``katanad serve [--config FILE]``: the long-running service (systemd ``Type=notify``)."""

from __future__ import annotations

import argparse
import signal
from pathlib import Path
from types import FrameType

from katanad.service.config import load_config
from katanad.service.daemon import Service, configure_logging

DEFAULT_CONFIG = Path("/etc/katanad/katanad.yaml")


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "serve", help="run the service: bus, tracker, Zenoh status and campaign control"
    )
    p.add_argument(
        "--config",
        type=Path,
        default=DEFAULT_CONFIG,
        help=f"service config YAML (default {DEFAULT_CONFIG}; see docs/LAB.md)",
    )
    p.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    config = load_config(args.config)
    configure_logging()
    service = Service(config)

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        service.request_stop(signal.Signals(signum).name)

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    return service.run()
