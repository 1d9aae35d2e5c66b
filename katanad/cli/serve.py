"""``katanad serve [--config FILE]``: the long-running service (systemd ``Type=notify``)."""

from __future__ import annotations

import argparse
import faulthandler
import signal
from pathlib import Path
from types import FrameType

from katanad.service.config import load_config
from katanad.service.daemon import Service
from katanad.service.logs import configure_logging
from katanad.service.notify import Notifier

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
    notifier = Notifier()
    service = Service(config, notifier)

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        service.request_stop(signal.Signals(signum).name)

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    # `systemctl kill -s USR1 katanad`: every thread's stack into the journal, for a hang.
    faulthandler.register(signal.SIGUSR1, all_threads=True)
    try:
        return service.run()
    finally:
        notifier.close()
