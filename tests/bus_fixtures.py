"""Motor-bus test rigs: an emulated arm on a private virtual channel, reached by the driver either
directly (python-can ``virtual``) or through the loopback socketcand bridge.

Used by the ``test_bus_*`` modules via ``pytest_plugins``; every rig gets a unique channel name,
a free port and its own non-volatile memory directory, and is torn down after the test.
"""

from __future__ import annotations

import dataclasses
import threading
import uuid
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import can
import pytest
from stock_arm import AT_THE_STOPS

from katanad.arm.canopen_arm import CanopenArm
from katanad.drivers.emulator.arm import ArmEmulator
from katanad.drivers.emulator.socketcand import SocketcandServer
from katanad.drivers.katana.config import ArmSettings, BusConfig
from katanad.emulation.physics import TruthPhysics
from katanad.emulation.truth import Truth
from katanad.kinematics.model import PAPER_TABLE2, FloatArray, parameters_from_mapping

TRANSPORTS = ("virtual", "socketcand")
HEARTBEAT_MS = 100
SETTINGS = ArmSettings(heartbeat_ms=HEARTBEAT_MS, boot_timeout_s=3.0)
TABLE2_TRUTH = Truth(params=parameters_from_mapping(PAPER_TABLE2), name="paper-table2")
#: Model angles of the mechanical stops homing drives to (protocols/katana450/README.md).


@dataclass
class Rig:
    """An emulated arm plus how the driver reaches it; ``restart()`` power-cycles the arm."""

    transport: str
    state_dir: Path
    speed: float
    truth: Truth
    channel: str = field(default_factory=lambda: f"katanad-test-{uuid.uuid4().hex}")
    server: SocketcandServer | None = None
    arms: list[CanopenArm] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.physics = TruthPhysics(self.truth)
        self.emulator = self._power_on()
        if self.transport == "socketcand":
            self.server = SocketcandServer(self.channel)

    def _power_on(self) -> ArmEmulator:
        return ArmEmulator(self.channel, self.physics, speed=self.speed, state_dir=self.state_dir)

    def true_joint_angles(self) -> FloatArray:
        """The joints' real angles (model degrees) as the emulated arm stands now."""
        return self.physics.joint_angles(*self.emulator.motor_state())

    @property
    def bus(self) -> BusConfig:
        if self.server is None:
            return BusConfig(interface="virtual", channel=self.channel)
        return BusConfig(
            "socketcand", "can0", options={"host": "127.0.0.1", "port": self.server.port}
        )

    def connect(
        self, home: bool = True, settings: ArmSettings = SETTINGS, enable: bool = True
    ) -> CanopenArm:
        """The arm opened, enabled (unless not ``enable``) and homed (unless not ``home``)."""
        arm = CanopenArm(self.bus, settings)
        self.arms.append(arm)
        arm.open()
        if enable:
            arm.enable()
        if home:
            arm.home()
        return arm

    def restart(self) -> None:
        """Power-cycle the emulated arm (same channel, same non-volatile memory)."""
        self.emulator.close()
        self.emulator = self._power_on()

    def close(self) -> None:
        for arm in self.arms:
            arm.close()
        if self.server is not None:
            self.server.close()
        self.emulator.close()


RigFactory = Callable[..., Rig]


@pytest.fixture(params=TRANSPORTS)
def make_rig(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[RigFactory]:
    """``make_rig(speed=0, truth=TABLE2_TRUTH, at_the_stops=False)`` on the parametrised
    transport; ``at_the_stops``: the arm switched on at its mechanical stops, so homing is over
    at once and a real-time test spends its time in the moves it is about."""
    rigs: list[Rig] = []

    def make(speed: float = 0.0, truth: Truth = TABLE2_TRUTH, at_the_stops: bool = False) -> Rig:
        if at_the_stops:
            truth = dataclasses.replace(truth, power_on_q_deg=AT_THE_STOPS)
        rig = Rig(request.param, tmp_path / f"nvm{len(rigs)}", speed, truth)
        rigs.append(rig)
        return rig

    yield make
    for rig in rigs:
        rig.close()


@pytest.fixture
def rig(make_rig: RigFactory) -> Rig:
    """An instant-motion (speed 0) rig."""
    return make_rig()


@pytest.fixture
def arm(rig: Rig) -> CanopenArm:
    """The driver connected to ``rig`` and homed."""
    return rig.connect()


@contextmanager
def sdo_downloads(channel: str, every_request: bool = False) -> Iterator[list[tuple[int, ...]]]:
    """The SDO download requests sent to the nodes on the channel while inside, in order: (node,
    index, sub, value) of each (expedited: the model's values are 4 bytes); with
    ``every_request``, every SDO request (uploads too)."""
    seen: list[tuple[int, ...]] = []
    lock = threading.Lock()

    def on_frame(message: can.Message) -> None:
        node, data = message.arbitration_id - 0x600, message.data
        download = len(data) == 8 and data[0] & 0xE0 == 0x20
        if 1 <= node <= 6 and (download or every_request):
            index, sub, value = int.from_bytes(data[1:3], "little"), data[3], data[4:8]
            with lock:
                seen.append((node, index, sub, int.from_bytes(value, "little")))

    listener = can.Bus(interface="virtual", channel=channel)
    notifier = can.Notifier(listener, [on_frame], timeout=0.05)
    try:
        yield seen
    finally:
        notifier.stop()
        listener.shutdown()
