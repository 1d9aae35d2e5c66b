"""The arm interface over a stock Katana 4xx controller (``katanad.drivers.kni``): model joint
angles to and from encoder counts by the arm's KNI configuration, and the model kept in that
configuration and katanad's model file (``katanad.arm.kni_store``)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from katanad.arm.coding import KNI_SIGN, KNI_ZERO_DEG, limits_of
from katanad.arm.interface import ArmIdentity, JointState, StoredModel
from katanad.arm.kni_store import KniModel, KniStore
from katanad.drivers.arrays import IntArray
from katanad.drivers.errors import DriverInputError
from katanad.drivers.katana.config import ArmSettings
from katanad.drivers.katana.motion import check_limits
from katanad.drivers.kni.config_file import KniConfig
from katanad.drivers.kni.controller import (
    JOINTS,
    MOTORS,
    KniController,
    KniSample,
    KniSettings,
)
from katanad.drivers.kni.link import KniLink, Where
from katanad.drivers.kni.protocol import MotorStatus
from katanad.kinematics.model import FloatArray

#: KNI has no heartbeat; a motor counts as operational (NMT's 5) while the controller answers.
_ANSWERING = 5


@dataclass(frozen=True)
class JointMapping:
    """Encoder counts <-> model joint angles of one arm: ``q = zero + (enc - offset) / cpd``,
    with ``cpd`` the signed counts per model degree and ``zero`` the model angle of the
    angleOffsets katanad counts from (``katanad.arm.kni_store``), by the arm's joint convention
    (``katanad.arm.coding``: q = sign * KNI angle + zero)."""

    encoder_offset: FloatArray  # (5,)
    counts_per_deg: FloatArray  # (5,)
    zero_deg: FloatArray  # (5,)

    @classmethod
    def of(cls, config: KniConfig, base_angle_offsets_deg: FloatArray) -> JointMapping:
        motors = [config.motors[j] for j in JOINTS]
        return cls(
            np.array([m.encoder_offset for m in motors], dtype=float),
            np.array([-m.encoders_per_cycle * m.rotation_direction / 360.0 for m in motors])
            * KNI_SIGN,
            KNI_SIGN * np.asarray(base_angle_offsets_deg, dtype=float) + KNI_ZERO_DEG,
        )

    def limits_deg(self, config: KniConfig) -> FloatArray:
        """The joint limits (5, 2) in model angles: the configuration's encoder ranges."""
        return limits_of(self.to_model(encoder_range(config).T).T)

    def to_model(self, counts: IntArray | FloatArray) -> FloatArray:
        q: FloatArray = self.zero_deg + (np.asarray(counts, dtype=float) - self.encoder_offset) / (
            self.counts_per_deg
        )
        return q

    def to_counts(self, q_deg: FloatArray) -> IntArray:
        exact = self.encoder_offset + (np.asarray(q_deg, dtype=float) - self.zero_deg) * (
            self.counts_per_deg
        )
        counts: IntArray = np.rint(exact).astype(np.int64)
        return counts


def encoder_range(config: KniConfig) -> IntArray:
    """Each joint's encoder range in counts (5, 2), as the controller has it: from
    ``encoderOffset`` (the stop found by calibration) over ``angleRange``."""
    return np.array([config.motors[j].encoder_range for j in JOINTS], dtype=np.int64)


def kni_settings(settings: ArmSettings) -> KniSettings:
    """The KNI driver's behaviour from the arm settings a plan gives every bus."""
    return KniSettings(
        velocity_deg_s=settings.velocity_deg_s,
        acceleration_deg_s2=settings.acceleration_deg_s2,
        move_timeout_s=settings.move_timeout_s,
        arrival_window_counts=settings.arrival_window_counts,
    )


class KniArm:
    """A Katana 4xx through its controller, as ``katanad.arm.interface.Arm``."""

    def __init__(self, where: Where, store: KniStore, settings: ArmSettings | None = None) -> None:
        self.where = where
        self.store = store
        self.settings = settings or ArmSettings()
        self._controller: KniController | None = None
        self._files: KniModel | None = None
        # Fixed while connected: a write changes angleOffsets and segments, never the encoders,
        # and the angles stay counted from the model file's base (read_model checks it).
        self._mapping: JointMapping | None = None

    # -- life cycle --------------------------------------------------------------------------

    @property
    def controller(self) -> KniController:
        if self._controller is None:
            raise DriverInputError("the arm is not open; open() first")
        return self._controller

    @property
    def model(self) -> StoredModel:
        if self._files is None:
            raise DriverInputError("the arm is not open; open() first")
        return self._files.stored()

    @property
    def identity(self) -> ArmIdentity:
        version = self.controller.master_version
        if version is None:
            raise DriverInputError("the arm is not open; open() first")
        major, minor = version
        return ArmIdentity(
            bus=f"KNI ({self.where.describe()})",
            controller=f"Katana 4xx controller, master firmware {major}.{minor}",
            devices={"configuration": str(self.store.config_path)},
        )

    @property
    def joint_limits_deg(self) -> FloatArray:
        if self._files is None:
            raise DriverInputError("the arm is not open; open() first")
        return self.mapping.limits_deg(self._files.config)

    @property
    def mapping(self) -> JointMapping:
        if self._mapping is None:
            raise DriverInputError("the arm is not open; open() first")
        return self._mapping

    def open(self) -> None:
        files = self.store.read()  # a bad configuration is refused before connecting
        mapping = JointMapping.of(files.config, files.base_angle_offsets_deg)
        controller = KniController(
            KniLink(self.where),
            encoder_range(files.config),
            mapping.counts_per_deg,
            kni_settings(self.settings),
        )
        controller.open()
        self._controller, self._files, self._mapping = controller, files, mapping

    def enable(self) -> None:
        self.controller.enable()

    def disable(self) -> None:
        self.controller.disable()

    def close(self) -> None:
        if self._controller is not None:
            self._controller.close()

    def __enter__(self) -> KniArm:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- state -------------------------------------------------------------------------------

    def check(self) -> None:
        self.controller.check()

    def heartbeats(self) -> dict[int, tuple[float | None, int | None]]:
        heard = self.controller.last_heard()
        return {m: (heard, None if heard is None else _ANSWERING) for m in MOTORS}

    def _state(self, sample: KniSample) -> JointState:
        return JointState(
            sample.counts,
            sample.status,
            self.mapping.to_model(sample.counts),
            target_reached=sample.all(MotorStatus.HOLDING),
            holding=sample.all(MotorStatus.HOLDING),
        )

    def read_positions(self) -> JointState:
        return self._state(self.controller.read_positions())

    def needs_homing(self) -> bool:
        return self.controller.needs_homing()

    # -- motion ------------------------------------------------------------------------------

    def home(self, timeout_s: float | None = None) -> JointState:
        return self._state(self.controller.home(timeout_s))

    def move_to(
        self,
        q_deg: FloatArray,
        velocity_deg_s: float | None = None,
        timeout_s: float | None = None,
        acceleration_deg_s2: float | None = None,
        on_state: Callable[[JointState], None] | None = None,
    ) -> JointState:
        # Refused in the caller's terms first; the driver checks the counts again.
        q = check_limits(q_deg, self.joint_limits_deg, "deg", "joint angles")
        targets = self.mapping.to_counts(q)
        told = None if on_state is None else lambda sample: on_state(self._state(sample))
        sample = self.controller.move_to(
            targets, velocity_deg_s, timeout_s, acceleration_deg_s2, told
        )
        return self._state(sample)

    def stop(self) -> None:
        self.controller.stop()

    def halt(self) -> None:
        self.controller.halt()

    def request_halt(self) -> None:
        self.controller.request_halt()

    @property
    def halted(self) -> bool:
        return self.controller.halted

    def recover(self) -> None:
        self.controller.recover()

    # -- the stored model --------------------------------------------------------------------

    def read_model(self) -> StoredModel:
        files = self.store.read()
        if self._files is not None and not np.array_equal(
            files.base_angle_offsets_deg, self._files.base_angle_offsets_deg
        ):
            # The angles this connection works with are counted from the old zero.
            raise DriverInputError(
                f"{self.store.model_path}: its base angleOffsets changed while the arm was "
                "connected; reconnect"
            )
        self._files = files
        return files.stored()

    def write_model(
        self,
        params: FloatArray,
        calibration_id: int,
        stamp: int | None = None,
        should_stop: Callable[[], bool] | None = None,
        effects: FloatArray | None = None,
    ) -> StoredModel:
        self._files = self.store.write(
            np.asarray(params, dtype=float), calibration_id, stamp, should_stop, effects
        )
        return self._files.stored()
