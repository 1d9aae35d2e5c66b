"""The arm interface over the CANopen driver (``katanad.drivers.katana``): model angles to and
from encoder counts, the 23-vector to and from the nodes' 0x2100 records and the 10 joint
effects to and from the joint nodes' 0x2103 (``katanad.arm.coding``),
with the stock arm's encoder ranges as the software limits the driver writes to the drives and
checks.

The records are counted in the arm's own joint convention, which every write marks in each
node's 0x2104; a model an earlier katanad stored under its old one is refused by the driver's
read (``ModelConventionError``, naming the nodes), so ``open()`` and ``read_model()`` never
turn it into a model here."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from katanad.arm.coding import (
    SOFT_LIMITS_COUNTS,
    counts_to_model,
    effect_records,
    effects_from_records,
    limits_of,
    link_records,
    model_to_counts,
    params_from_records,
)
from katanad.arm.interface import ArmIdentity, JointState, StoredModel
from katanad.drivers.katana.arm import KatanaArm
from katanad.drivers.katana.cia402 import Status
from katanad.drivers.katana.config import ArmSettings, BusConfig
from katanad.drivers.katana.errors import BootError
from katanad.drivers.katana.link import JointSample
from katanad.drivers.katana.model_store import StoredRecords
from katanad.drivers.katana.motion import check_limits
from katanad.kinematics.model import FloatArray

#: The soft limits the driver writes to the nodes (0x607D), in model angles.
_LIMITS_DEG = limits_of(counts_to_model(SOFT_LIMITS_COUNTS.T).T)


def _state(sample: JointSample) -> JointState:
    return JointState(
        sample.counts,
        sample.status,
        counts_to_model(sample.counts),
        target_reached=sample.target_reached,
        # The statusword's quick-stop bit is active low: clear on every joint = all holding.
        holding=not bool(np.any(sample.status & Status.QUICK_STOP)),
    )


def _model(stored: StoredRecords) -> StoredModel:
    return StoredModel(
        params_from_records(stored.records),
        {str(node): stamp for node, stamp in stored.stamps.items()},
        {str(node): cal for node, cal in stored.calibration_ids.items()},
        stored.mixed(),
        effects_from_records(stored.effects),
        stored.effects_supported,
    )


class CanopenArm:
    """A Katana 450 on a CANopen bus, as ``katanad.arm.interface.Arm``; ``driver`` is the
    connection in the arm's own terms."""

    def __init__(self, bus: BusConfig, settings: ArmSettings | None = None) -> None:
        self.driver = KatanaArm(bus, SOFT_LIMITS_COUNTS, settings)
        self._model: StoredModel | None = None

    @property
    def settings(self) -> ArmSettings:
        return self.driver.settings

    @settings.setter
    def settings(self, settings: ArmSettings) -> None:
        self.driver.settings = settings

    @property
    def model(self) -> StoredModel:
        if self._model is None:
            raise BootError(None, "the arm is not open; open() first")
        return self._model

    @property
    def joint_limits_deg(self) -> FloatArray:
        return _LIMITS_DEG

    @property
    def identity(self) -> ArmIdentity:
        nodes = self.driver.identity
        if not nodes:
            raise BootError(None, "the arm is not open; open() first")
        first = next(iter(nodes.values()))
        bus = self.driver.bus
        where = ", ".join(f"{k} {v}" for k, v in bus.options.items() if k in ("host", "port"))
        return ArmIdentity(
            bus=f"CANopen ({bus.interface} {bus.channel}{', ' + where if where else ''})",
            controller=f"{len(nodes)} nodes, vendor 0x{first.vendor:08X}, product {first.product}",
            devices={
                f"node {n}": f"revision 0x{i.revision:08X}, serial {i.serial}"
                for n, i in nodes.items()
            },
            problems=tuple(f"node {n}: {i.problem}" for n, i in nodes.items() if i.problem),
        )

    # -- life cycle --------------------------------------------------------------------------

    def open(self) -> None:
        self.driver.open()
        assert self.driver.records is not None  # open() read them
        self._model = _model(self.driver.records)

    def enable(self) -> None:
        self.driver.enable()

    def disable(self) -> None:
        self.driver.disable()

    def close(self) -> None:
        self.driver.close()

    def __enter__(self) -> CanopenArm:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- state -------------------------------------------------------------------------------

    def check(self) -> None:
        self.driver.check()

    def heartbeats(self) -> dict[int, tuple[float | None, int | None]]:
        return self.driver.heartbeats()

    def read_positions(self) -> JointState:
        return _state(self.driver.read_positions())

    def needs_homing(self) -> bool:
        return self.driver.needs_homing()

    # -- motion ------------------------------------------------------------------------------

    def check_limits(self, q_deg: FloatArray) -> FloatArray:
        """``q_deg`` as a (5,) array if every joint is inside the arm's joint limits."""
        return check_limits(q_deg, _LIMITS_DEG, "deg", "joint angles")

    def home(self, timeout_s: float | None = None) -> JointState:
        return _state(self.driver.home(timeout_s))

    def move_to(
        self,
        q_deg: FloatArray,
        velocity_deg_s: float | None = None,
        timeout_s: float | None = None,
        acceleration_deg_s2: float | None = None,
        on_state: Callable[[JointState], None] | None = None,
    ) -> JointState:
        # Refused in the caller's terms first; the driver checks the counts again.
        targets = model_to_counts(self.check_limits(q_deg))
        told = None if on_state is None else lambda sample: on_state(_state(sample))
        return _state(
            self.driver.move_to(targets, velocity_deg_s, timeout_s, acceleration_deg_s2, told)
        )

    def stop(self) -> None:
        self.driver.stop()

    def halt(self) -> None:
        self.driver.halt()

    def request_halt(self) -> None:
        self.driver.request_halt()

    @property
    def halted(self) -> bool:
        return self.driver.halted

    def recover(self) -> None:
        self.driver.recover()

    # -- the stored model --------------------------------------------------------------------

    def read_model(self) -> StoredModel:
        return _model(self.driver.read_model())

    def write_model(
        self,
        params: FloatArray,
        calibration_id: int,
        stamp: int | None = None,
        should_stop: Callable[[], bool] | None = None,
        effects: FloatArray | None = None,
    ) -> StoredModel:
        records = link_records(np.asarray(params, dtype=float))
        stored = self.driver.write_model(
            records, calibration_id, stamp, should_stop, effects=effect_records(effects)
        )
        self._model = _model(stored)
        return self._model
