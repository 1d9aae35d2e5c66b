"""Typed faults of the motor bus. Each names the joint (node) it concerns, so a campaign log or
CLI message says *which* joint collided, fell silent or refused a value."""

from __future__ import annotations

from katanad.errors import FaultError, InputError


def _where(node: int | None) -> str:
    if node is None:
        return "bus"
    return "gripper (node 6)" if node == 6 else f"joint {node} (node {node})"


class BusError(FaultError):
    """A fault of the motor bus or of one node on it; ``node`` is None for the bus as a whole."""

    def __init__(self, node: int | None, message: str) -> None:
        super().__init__(f"{_where(node)}: {message}")
        self.node = node
        self.detail = message


class BootError(BusError):
    """A node did not boot, did not answer, or is not a Katana 450 controller."""


class NodeLostError(BusError):
    """A node's heartbeat stopped for longer than three heartbeat periods."""


class FollowingError(BusError):
    """The joint fell too far behind its demanded position: a collision or a blocked joint."""


class EmergencyError(BusError):
    """The node sent an EMCY message."""

    def __init__(self, node: int, code: int, message: str) -> None:
        super().__init__(node, f"EMCY 0x{code:04X} {message}")
        self.code = code


class MoveTimeoutError(BusError):
    """A move or homing did not reach its target in time."""


class NotHomedError(BusError):
    """The joint's encoder is not referenced: run the mechanical-stop calibration first."""


class HaltedError(BusError):
    """The arm was halted (``halt()`` or ``request_halt()``): it holds, and every move is refused
    until ``recover()``."""


class ParameterWriteError(BusError):
    """Writing the link parameters failed; the message says whether the old set was restored."""


class LimitError(InputError):
    """A target outside the joints' software limits; refused before anything moved."""

    def __init__(self, joint: int, value_deg: float, lower: float, upper: float) -> None:
        super().__init__(
            f"joint {joint}: target {value_deg:.4f} deg is outside the software limits "
            f"[{lower:g}, {upper:g}] deg"
        )
        self.node = joint
