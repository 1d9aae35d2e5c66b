"""The arm and the tracker a campaign works with, connected from the plan.

``bus.kind: can`` opens a python-can bus (any interface, socketcand included) with the Katana
driver, and the tracker over TCP. ``bus.kind: emulator`` first starts the arm emulator on a
private python-can virtual channel and the tracker emulator on a free loopback port
(:func:`start_emulators`), then connects to them through exactly the same driver and client
code: the emulator stands in for the hardware, not for the driver. The arm comes from the
backend table (``katanad.arm.backends``), opened, then enabled: a campaign moves it.
"""

from __future__ import annotations

import contextlib
import shutil
import tempfile
import threading
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from katanad.arm.backends import arm_for
from katanad.arm.interface import Arm, JointState
from katanad.calibration.problem import rotation_vector_matrix
from katanad.campaign.stop import StopRequested, pause
from katanad.drivers.katana.config import ArmSettings
from katanad.drivers.tracker import (
    DEFAULT_GEOMETRY,
    BaseTransform,
    FrameSource,
    MarkerGeometry,
    MarkerStreamClient,
    NdiClient,
)
from katanad.errors import FaultError
from katanad.kinematics.model import FloatArray, within_limits
from katanad.plan import Plan
from katanad.plan_tracker import read_definitions

if TYPE_CHECKING:  # the emulators load only when a plan asks for them
    from katanad.drivers.emulator.arm import ArmEmulator
    from katanad.drivers.emulator.kni_server import KniServer
    from katanad.drivers.emulator.tracker import TrackerEmulator


@dataclass
class Hardware:
    """The connected arm and tracker, and the plan's base frame. ``on_state`` is told each
    joint state the driver polls during a move (``katanad.telemetry.moving_joints``: the live
    view and Zenoh see the arm move, not only where it stops)."""

    arm: Arm
    tracker: FrameSource
    base: BaseTransform
    on_state: Callable[[JointState], None] | None = None


@dataclass(frozen=True)
class Emulators:
    """The in-process emulators of a ``bus.kind: emulator`` plan: the arm on the private virtual
    CAN channel ``channel``, the tracker watching it on a loopback port; with ``bus.emulate:
    kni`` also the arm's KNI controller on a loopback port, whose configuration file is
    ``kni_config`` (the plan's ``bus.config``, else a private copy of the stock one)."""

    arm: ArmEmulator
    tracker: TrackerEmulator
    channel: str
    kni: KniServer | None = None
    kni_config: Path | None = None


def base_transform(plan: Plan) -> BaseTransform:
    t = plan.tracker
    rotation, _ = rotation_vector_matrix(np.array(t.base_rotation_deg))
    return BaseTransform(np.array(t.base_translation_mm), rotation)


def marker_geometry(plan: Plan) -> MarkerGeometry:
    markers = plan.tracker.markers_mm
    return DEFAULT_GEOMETRY if markers is None else MarkerGeometry(np.array(markers))


def arm_settings(plan: Plan) -> ArmSettings:
    m, b = plan.motion, plan.bus
    return ArmSettings(
        heartbeat_ms=b.heartbeat_ms,
        velocity_deg_s=float(min(m.velocity_deg_s)),
        acceleration_deg_s2=float(min(m.acceleration_deg_s2)),
        move_timeout_s=m.move_timeout_s,
    )


_SETTLE_READS = 20


def arrival_directions(plan: Plan, here: FloatArray, target: FloatArray) -> FloatArray:
    """The direction (+1, -1) each joint arrives at ``target`` from ``here`` when moved there
    with ``move_to_pose``: always from below with a unidirectional final approach."""
    if plan.motion.final_approach == "unidirectional":
        return np.ones_like(np.asarray(target, dtype=float))
    direction: FloatArray = np.sign(np.asarray(target, dtype=float) - here)
    return direction


def lead_in_deg(plan: Plan) -> float:
    """How far below each pose ``move_to_pose`` first goes on every joint (0: straight)."""
    m = plan.motion
    return m.final_approach_deg if m.final_approach == "unidirectional" else 0.0


def commandable(
    plan: Plan, limits_deg: FloatArray, q_deg: FloatArray, slack_deg: FloatArray | float = 0.0
) -> NDArray[np.bool_]:
    """Per pose (rows of ``q_deg``), whether ``move_to_pose`` can command it inside the arm's
    joint limits ``limits_deg``: the pose moved by up to ``slack_deg`` either way (joint-effect
    compensation), and its unidirectional lead-in below that."""
    q = np.atleast_2d(q_deg)
    ok: NDArray[np.bool_] = within_limits(q + slack_deg, limits_deg) & within_limits(
        q - slack_deg - lead_in_deg(plan), limits_deg
    )
    return ok


def move_to_pose(
    hw: Hardware,
    q_deg: FloatArray,
    plan: Plan,
    on_move: Callable[[FloatArray], None] | None = None,
) -> JointState:
    """Move to a pose with the plan's motion. With ``motion.final_approach: unidirectional``
    the arm goes first to a point ``final_approach_deg`` below the pose on every joint, so each
    joint arrives travelling upwards: its play is always taken up on the same side, and the
    geometric model absorbs it (the metrologist's alternative to modelling backlash).
    ``on_move(target)`` is told each target before the arm moves to it, ``hw.on_state`` each
    state on the way."""
    motion, lead_in = arm_settings(plan), lead_in_deg(plan)
    q = np.asarray(q_deg, dtype=float)
    targets = [q - lead_in, q] if lead_in else [q]
    for target in targets:
        if on_move is not None:
            on_move(target)
        state = hw.arm.move_to(
            target,
            motion.velocity_deg_s,
            motion.move_timeout_s,
            motion.acceleration_deg_s2,
            hw.on_state,
        )
    return state


def settle(arm: Arm, plan: Plan, stop: threading.Event | None = None) -> JointState:
    """Wait ``motion.settle_s``, then until two consecutive encoder reads agree within
    ``motion.settle_counts``: what is recorded is where the arm actually stands. A ``stop`` set
    meanwhile ends the wait at once (StopRequested)."""
    pause(stop, plan.motion.settle_s)
    tolerance = plan.motion.settle_counts
    state = arm.read_positions()
    for _ in range(_SETTLE_READS):
        if stop is not None and stop.is_set():
            raise StopRequested
        again = arm.read_positions()
        if np.all(np.abs(again.counts - state.counts) <= tolerance):
            return again
        state = again
    raise FaultError(f"encoders did not settle within {tolerance} counts")


def _tracker_client(plan: Plan, host: str, port: int) -> FrameSource:
    t = plan.tracker
    if t.protocol == "jsonl":
        return MarkerStreamClient(host, port, geometry=marker_geometry(plan), timeout_s=t.timeout_s)
    return NdiClient(
        host,
        port,
        timeout_s=t.timeout_s,
        tool_definitions=read_definitions(t, "plan"),
        tool=t.tool,
        # A serial tracker (a Polaris Spectra, an Aurora); the emulator bus's tracker is its own.
        device=t.device if plan.bus.kind != "emulator" else None,
        baudrate=t.baudrate,
    )


@contextlib.contextmanager
def start_emulators(plan: Plan) -> Iterator[Emulators]:
    """The emulated arm (the plan's ``bus.truth``, else the Table 2 arm) and tracker a
    ``bus.kind: emulator`` plan connects to, stopped (threads joined) however the block ends.
    A test that injects faults starts them itself and hands them to :func:`connect`."""
    from katanad.drivers.emulator.arm import ArmEmulator
    from katanad.drivers.emulator.tracker import (
        TrackerEmulator,
        TrackerEmulatorConfig,
        frame_rate_for,
    )
    from katanad.emulation.physics import TruthPhysics, watching
    from katanad.emulation.truth import emulator_truth

    bus = plan.bus
    channel = f"katanad-{uuid.uuid4().hex[:8]}"
    truth = emulator_truth(bus.truth)
    physics = TruthPhysics(truth)
    config = watching(
        truth,
        TrackerEmulatorConfig(
            rate_hz=frame_rate_for(bus.speed),
            geometry=marker_geometry(plan),
            base=base_transform(plan),
        ),
    )
    with (
        ArmEmulator(channel, physics, speed=bus.speed) as arm,
        TrackerEmulator(arm, config) as tracker,
        contextlib.ExitStack() as kni,
    ):
        if bus.emulate != "kni":
            yield Emulators(arm, tracker, channel)
            return
        from katanad.drivers.emulator.kni_server import KniServer
        from katanad.protocols.katana450 import KNI_CONFIG

        server = kni.enter_context(KniServer(arm))
        if bus.config:
            kni_config = Path(bus.config)
        else:  # the emulated arm's own configuration, gone with the emulator
            private = Path(kni.enter_context(tempfile.TemporaryDirectory(prefix="katanad-kni-")))
            kni_config = private / KNI_CONFIG.name
            shutil.copyfile(KNI_CONFIG, kni_config)
        yield Emulators(arm, tracker, channel, server, kni_config)


@contextlib.contextmanager
def connect(plan: Plan, emulators: Emulators | None = None) -> Iterator[Hardware]:
    """Everything the campaign needs, closed again (threads joined) however the block ends.

    A ``bus.kind: emulator`` plan connects to ``emulators`` if given (they outlive the block),
    else to emulators of its own."""
    with contextlib.ExitStack() as stack:
        bus, tracker = plan.bus, plan.tracker
        if bus.kind == "emulator":
            if emulators is None:
                emulators = stack.enter_context(start_emulators(plan))
            if emulators.kni is not None:  # the same arm, through its KNI controller
                bus = replace(
                    bus,
                    kind="kni",
                    host="127.0.0.1",
                    port=emulators.kni.port,
                    config=str(emulators.kni_config),
                )
            else:
                bus = replace(bus, interface="virtual", channel=emulators.channel)
            host, port = "127.0.0.1", emulators.tracker.port
        else:
            host, port = tracker.host, tracker.port
        arm = stack.enter_context(arm_for(bus, arm_settings(plan)))
        arm.enable()  # the campaign moves the arm; opening it alone enables nothing
        client = _tracker_client(plan, host, port)
        stack.enter_context(client)  # type: ignore[arg-type]
        yield Hardware(arm, client, base_transform(plan))
