"""Where the motor bus is and how the driver behaves on it."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any


@dataclass(frozen=True)
class BusConfig:
    """Where the bus is: any python-can interface; ``options`` go to ``can.Bus`` unchanged
    (``host``/``port`` for socketcand, ``fd`` for adapters that have it, ...)."""

    interface: str = "socketcan"
    channel: str = "can0"
    bitrate: int = 1_000_000
    options: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class ArmSettings:
    """Driver behaviour. Velocities are per joint, in joint degrees (the encoders' scale)."""

    # Written to every node's 0x1017; 3 silent periods = node lost (NodeLink.check says when).
    heartbeat_ms: int = 100
    boot_timeout_s: float = 5.0
    sync_timeout_s: float = 0.25  # wait for all TPDOs after one SYNC
    poll_period_s: float = 0.01  # SYNC rate while the arm moves (100 Hz)
    velocity_deg_s: float = 40.0  # of the joint that moves furthest
    acceleration_deg_s2: float = 80.0
    following_error_deg: float = 2.0  # 0x6065 window: the collision threshold
    move_timeout_s: float = 60.0
    arrival_window_counts: int = 10  # a settled joint this close to its target has arrived
