"""Which arm implementation a plan's ``bus.kind`` names, the way python-can picks an interface:
one table, one entry per kind, each building an arm (not yet opened) from the bus section."""

from __future__ import annotations

from collections.abc import Callable, Mapping

from katanad.arm.canopen_arm import CanopenArm
from katanad.arm.interface import Arm
from katanad.drivers.katana.config import ArmSettings, BusConfig
from katanad.plan import BusPlan

#: Builds the arm of a bus section with the given driver settings.
ArmBackend = Callable[[BusPlan, ArmSettings], Arm]


def bus_config(bus: BusPlan) -> BusConfig:
    """The python-can bus of a bus section: its interface and channel, with the socketcand
    server's address where that is the interface."""
    options = {}
    if bus.interface == "socketcand":
        options = {"host": bus.host or "127.0.0.1", "port": bus.port}
    return BusConfig(bus.interface, bus.channel, bus.bitrate, options)


def _canopen(bus: BusPlan, settings: ArmSettings) -> Arm:
    return CanopenArm(bus_config(bus), settings)


BACKENDS: Mapping[str, ArmBackend] = {
    "can": _canopen,
    # The in-process emulator is a CANopen arm on a private virtual channel: the caller that
    # started it names that channel in the bus section (interface virtual).
    "emulator": _canopen,
}


def arm_for(bus: BusPlan, settings: ArmSettings) -> Arm:
    """The arm a (validated) bus section names, not yet opened (``with arm_for(...) as arm``
    opens it)."""
    return BACKENDS[bus.kind](bus, settings)
