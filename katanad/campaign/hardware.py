"""The arm and the tracker a campaign works with, connected from the plan.

``bus.kind: can`` opens a python-can bus (any interface, socketcand included) with the Katana
driver, and the tracker over TCP. ``bus.kind: emulator`` first starts the arm emulator on a
private python-can virtual channel and the tracker emulator on a free loopback port, then
connects to them through exactly the same driver and client code: the emulator stands in for
the hardware, not for the driver.
"""

from __future__ import annotations

import contextlib
import threading
import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from katanad.calibration.problem import rotation_vector_matrix
from katanad.campaign.stop import StopRequested, pause
from katanad.drivers.emulator.truth import Truth, load_truth
from katanad.drivers.katana.arm import ArmSettings, BusConfig, JointState, KatanaArm
from katanad.drivers.tracker import (
    DEFAULT_GEOMETRY,
    BaseTransform,
    FrameSource,
    MarkerGeometry,
    MarkerStreamClient,
    NdiClient,
)
from katanad.errors import FaultError
from katanad.kinematics.model import PAPER_TABLE2, parameters_from_mapping
from katanad.plan import Plan


@dataclass
class Hardware:
    arm: KatanaArm
    tracker: FrameSource
    base: BaseTransform
    # The in-process emulators (bus.kind emulator), for fault-injection tests only: the campaign
    # itself never looks at them.
    emulator: Any = None
    tracker_emulator: Any = None


def emulator_truth(path: str | Path | None) -> Truth:
    """The emulated arm's truth: the file given, else the paper's Table 2 arm, built from the
    model's own table (no data file to find: an installed katanad runs from any directory)."""
    if path is None:
        return Truth(params=parameters_from_mapping(PAPER_TABLE2), name="paper-table2")
    return load_truth(path)


def base_transform(plan: Plan) -> BaseTransform:
    t = plan["tracker"]
    rotation, _ = rotation_vector_matrix(np.array(t["base_rotation_deg"]))
    return BaseTransform(np.array(t["base_translation_mm"]), rotation)


def marker_geometry(plan: Plan) -> MarkerGeometry:
    markers = plan["tracker"]["markers_mm"]
    return DEFAULT_GEOMETRY if markers is None else MarkerGeometry(np.array(markers))


def arm_settings(plan: Plan) -> ArmSettings:
    m, b = plan["motion"], plan["bus"]
    return ArmSettings(
        heartbeat_ms=b["heartbeat_ms"],
        velocity_deg_s=float(min(m["velocity_deg_s"])),
        acceleration_deg_s2=float(min(m["acceleration_deg_s2"])),
        move_timeout_s=m["move_timeout_s"],
    )


def bus_config(plan: Plan) -> BusConfig:
    """The python-can bus of a ``bus.kind: can`` plan."""
    bus = plan["bus"]
    options = {}
    if bus["interface"] == "socketcand":
        options = {"host": bus["host"] or "127.0.0.1", "port": bus["port"]}
    return BusConfig(bus["interface"], bus["channel"], bus["bitrate"], options)


_SETTLE_READS = 20


def settle(arm: KatanaArm, plan: Plan, stop: threading.Event | None = None) -> JointState:
    """Wait ``motion.settle_s``, then until two consecutive encoder reads agree within
    ``motion.settle_counts``: what is recorded is where the arm actually stands. A ``stop`` set
    meanwhile ends the wait at once (StopRequested)."""
    pause(stop, plan["motion"]["settle_s"])
    tolerance = plan["motion"]["settle_counts"]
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
    t = plan["tracker"]
    if t["protocol"] == "jsonl":
        return MarkerStreamClient(
            host, port, geometry=marker_geometry(plan), timeout_s=t["timeout_s"]
        )
    return NdiClient(host, port, timeout_s=t["timeout_s"])


@contextlib.contextmanager
def connect(plan: Plan) -> Iterator[Hardware]:
    """Everything the campaign needs, closed again (threads joined) however the block ends."""
    with contextlib.ExitStack() as stack:
        bus, tracker = plan["bus"], plan["tracker"]
        emulator = emulated = None
        if bus["kind"] == "emulator":
            from katanad.drivers.emulator.arm import ArmEmulator
            from katanad.drivers.emulator.tracker import (
                TrackerEmulator,
                TrackerEmulatorConfig,
                frame_rate_for,
            )

            channel = f"katanad-{uuid.uuid4().hex[:8]}"
            truth = emulator_truth(bus["truth"])
            emulator = stack.enter_context(ArmEmulator(channel, truth, speed=bus["speed"]))
            emulated = TrackerEmulator(
                emulator,
                TrackerEmulatorConfig(
                    rate_hz=frame_rate_for(bus["speed"]),
                    geometry=marker_geometry(plan),
                    base=base_transform(plan),
                ),
            )
            emulated.start()
            stack.callback(emulated.stop)
            config = BusConfig("virtual", channel, bus["bitrate"])
            host, port = "127.0.0.1", emulated.port
        else:
            config = bus_config(plan)
            host, port = tracker["host"], tracker["port"]
        arm = stack.enter_context(KatanaArm(config, arm_settings(plan)))
        client = _tracker_client(plan, host, port)
        stack.enter_context(client)  # type: ignore[arg-type]
        yield Hardware(arm, client, base_transform(plan), emulator, emulated)
