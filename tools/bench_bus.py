"""Round trips of the Katana 450 motor bus against the emulator (a benchmark, not a timed test).

For each transport (python-can ``virtual`` in-process, and the loopback socketcand bridge) it
measures, after a warm-up, the median and spread of:
- position read: one SYNC and the five joints' TPDOs (``CanopenArm.read_positions``);
- parameter write: one confirmed SDO download of a REAL32 link parameter (0x2100:02, node 3);
- model write: ``CanopenArm.write_model`` (6 nodes x 7 downloads, read-back, 0x1010 store);
- move: ``CanopenArm.move_to`` between two poses with the emulator at speed 0 (bus overhead only,
  the cost per pose of a campaign on an instant arm).

    python tools/bench_bus.py [--repeat N]
"""

from __future__ import annotations

import argparse
import logging
import statistics
import tempfile
import time
import uuid
from collections.abc import Callable, Iterator
from contextlib import ExitStack, contextmanager
from pathlib import Path

import can
import canopen
import numpy as np

from katanad.arm.canopen_arm import CanopenArm
from katanad.drivers.emulator.arm import ArmEmulator
from katanad.drivers.emulator.socketcand import SocketcandServer
from katanad.drivers.katana import cia402 as co
from katanad.drivers.katana.config import BusConfig
from katanad.emulation.physics import TruthPhysics
from katanad.kinematics.model import NOMINAL
from katanad.protocols.katana450 import JOINT_EDS


def _median_ms(fn: Callable[[], object], repeat: int) -> tuple[float, float, float]:
    fn()  # warm-up
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        times.append((time.perf_counter() - start) * 1000.0)
    return statistics.median(times), min(times), max(times)


@contextmanager
def _rig(transport: str, state: Path) -> Iterator[BusConfig]:
    channel = f"katanad-bench-{uuid.uuid4().hex}"
    with ExitStack() as stack:
        stack.enter_context(ArmEmulator(channel, TruthPhysics(), speed=0, state_dir=state))
        if transport == "virtual":
            yield BusConfig("virtual", channel)
        else:
            server = stack.enter_context(SocketcandServer(channel))
            yield BusConfig(
                "socketcand", "can0", options={"host": "127.0.0.1", "port": server.port}
            )


@contextmanager
def _sdo_client(bus: BusConfig, node_id: int) -> Iterator[canopen.RemoteNode]:
    """A second client on the same bus, to time one bare SDO download."""
    network = canopen.Network(can.Bus(interface=bus.interface, channel=bus.channel, **bus.options))
    network.NOTIFIER_CYCLE = 0.05
    node = canopen.RemoteNode(node_id, str(JOINT_EDS))
    network.add_node(node)
    network.connect()
    try:
        yield node
    finally:
        network.disconnect()


def _bench(bus: BusConfig, repeat: int) -> list[tuple[str, tuple[float, float, float]]]:
    with CanopenArm(bus) as arm, _sdo_client(bus, 3) as node:
        arm.enable()
        arm.home()
        a2 = node.sdo[co.LINK_PARAMETERS][2]

        def write_one() -> None:
            a2.raw = 190.0

        poses = iter(
            np.resize(
                [[10.0, 20.0, 30.0, -40.0, 50.0], [-10.0, 40.0, -30.0, 40.0, -50.0]],
                (2 * repeat + 2, 5),
            )
        )
        return [
            ("position read", _median_ms(arm.read_positions, repeat)),
            ("move", _median_ms(lambda: arm.move_to(next(poses)), repeat)),
            ("parameter write", _median_ms(write_one, repeat)),
            ("model write", _median_ms(lambda: arm.write_model(NOMINAL, 1), max(repeat // 10, 5))),
        ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=200)
    args = parser.parse_args()
    # python-can's socketcand client warns whenever TCP splits a frame across reads; normal here.
    logging.getLogger("can.interfaces.socketcand.socketcand").setLevel(logging.ERROR)
    print(f"{'transport':<11} {'operation':<16} {'median ms':>10} {'min..max ms':>18}")
    for transport in ("virtual", "socketcand"):
        with tempfile.TemporaryDirectory() as state, _rig(transport, Path(state)) as bus:
            rows = _bench(bus, args.repeat)
        for name, (median, low, high) in rows:
            print(f"{transport:<11} {name:<16} {median:>10.3f} {low:>8.3f}..{high:<8.3f}")


if __name__ == "__main__":
    main()
