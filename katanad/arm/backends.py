"""Which arm implementation a plan's ``bus.kind`` names, the way python-can picks an interface:
one table, one entry per kind, each building an arm (not yet opened) from the bus section."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path

from katanad.arm.canopen_arm import CanopenArm
from katanad.arm.coding import STOCK_LIMITS_DEG
from katanad.arm.interface import Arm
from katanad.arm.kni_arm import JointMapping, KniArm
from katanad.arm.kni_store import KniStore
from katanad.drivers.katana.config import ArmSettings, BusConfig
from katanad.drivers.kni.config_band import read_config_file
from katanad.drivers.kni.link import SerialLine, TcpAddress, Where
from katanad.errors import InputError
from katanad.kinematics.model import FloatArray
from katanad.plan import BusPlan

#: Builds the arm of a bus section with the given driver settings.
ArmBackend = Callable[[BusPlan, ArmSettings], Arm]


def bus_config(bus: BusPlan) -> BusConfig:
    """The python-can bus of a bus section: its interface and channel, with the socketcand
    server's address where that is the interface."""
    options = {}
    if bus.interface == "socketcand":
        options = {"host": bus.host or "127.0.0.1", "port": bus.tcp_port()}
    return BusConfig(bus.interface, bus.channel, bus.bitrate, options)


def _canopen(bus: BusPlan, settings: ArmSettings) -> Arm:
    return CanopenArm(bus_config(bus), settings)


def kni_where(bus: BusPlan) -> Where:
    """The controller of a ``kni`` bus section: its serial line if it names one, else TCP."""
    if bus.device:
        return SerialLine(bus.device, bus.baudrate)
    return TcpAddress(str(bus.host), bus.tcp_port())


def _kni(bus: BusPlan, settings: ArmSettings) -> Arm:
    if not bus.config:  # validation requires it; the in-process emulator supplies its own copy
        raise InputError("bus.config: a KNI arm needs its configuration file")
    return KniArm(kni_where(bus), _kni_store(bus), settings)


BACKENDS: Mapping[str, ArmBackend] = {
    "can": _canopen,
    # The in-process emulator is a CANopen arm on a private virtual channel: the caller that
    # started it names that channel in the bus section (interface virtual).
    "emulator": _canopen,
    "kni": _kni,
}


def planned_joint_limits(bus: BusPlan) -> FloatArray:
    """The joint limits (5, 2, model degrees) of the arm a bus section names, known without
    connecting: a KNI arm's from its configuration file (a bad one is refused, naming it); a
    CANopen arm's are the stock ranges its driver writes to the nodes, and so are those of the
    emulators, which stand in for a stock arm. What a plan's poses are planned within."""
    if bus.kind == "kni" and bus.config:
        files = _kni_store(bus).read()
        return JointMapping.of(files.config, files.base_angle_offsets_deg).limits_deg(files.config)
    return STOCK_LIMITS_DEG


def check_model_writable(bus: BusPlan) -> None:
    """Refuse (``InputError``), before anything connects, a model write that could not happen:
    a KNI arm's model goes into files (``KniStore.check_writable``: their directories, modes and
    owners). A CANopen arm keeps its model in its nodes: nothing to try before connecting."""
    if bus.config and (bus.kind == "kni" or (bus.kind == "emulator" and bus.emulate == "kni")):
        _kni_store(bus).check_writable()


def _kni_store(bus: BusPlan) -> KniStore:
    config = Path(str(bus.config))
    # Read once here, bounded, before the store reads it whole: a FIFO, a device (/dev/zero),
    # a symlink loop or a 54 MB file named as bus.config is refused at once, naming the key
    # (issue 27), not waited on, read until memory runs out, or reported as an internal error.
    read_config_file(config, f"bus.config {config}")
    return KniStore(config, Path(bus.model) if bus.model else None)


def arm_for(bus: BusPlan, settings: ArmSettings) -> Arm:
    """The arm a (validated) bus section names, not yet opened (``with arm_for(...) as arm``
    opens it)."""
    return BACKENDS[bus.kind](bus, settings)
