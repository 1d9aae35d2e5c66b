"""Typed faults of the motor bus. Each names the joint (node) it concerns, so a campaign log or
CLI message says *which* joint collided, fell silent or refused a value."""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from enum import Enum

from ..errors import (
    ArmCollisionError,
    ArmFaultError,
    ArmHaltedError,
    DriverInputError,
    ModelWriteError,
)


def _where(node: int | None) -> str:
    if node is None:
        return "bus"
    return "gripper (node 6)" if node == 6 else f"joint {node} (node {node})"


class BusError(ArmFaultError):
    """A fault of the motor bus or of one node on it; ``node`` is None for the bus as a whole."""

    def __init__(self, node: int | None, message: str, where: str | None = None) -> None:
        super().__init__(f"{where or _where(node)}: {message}")
        self.node = node
        self.detail = message


class BootError(BusError):
    """A node did not boot, did not answer, or is not a Katana 450 controller."""


class NodeLostError(BusError):
    """A node's heartbeat stopped for longer than three heartbeat periods."""


class FollowingError(BusError, ArmCollisionError):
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


class EnableError(BusError):
    """A drive did not reach the CiA 402 state it was commanded to (enable or disable)."""


class NotEnabledError(BusError):
    """A move or homing asked of drives that are not enabled (``enable()`` first)."""


class HaltedError(BusError, ArmHaltedError):
    """The arm was halted (``halt()`` or ``request_halt()``): it holds, and every move is refused
    until ``recover()``."""


class ModelConventionError(BusError):
    """Nodes hold a written model (stamp non-zero) that is not counted in the arm's own joint
    convention (their model-convention object 0x2104 absent, or not 2): katanad's earlier
    convention counted the joint zeros from another angle base, so the model is refused on read,
    never taken as if it were in this one. ``nodes`` names them all."""

    def __init__(self, nodes: Sequence[int], message: str) -> None:
        super().__init__(nodes[0] if len(nodes) == 1 else None, message, nodes_text(nodes))
        self.nodes = tuple(nodes)


class Holds(Enum):
    """What one node's memory holds after a model write that did not complete."""

    OLD = "old"  # the set it held before the write
    NEW = "new"  # the set being written
    UNKNOWN = "unknown"  # either, or part of each: the bus failed while this node was changed


class ArmSet(Enum):
    """What the six nodes hold together."""

    OLD = "old"
    NEW = "new"
    MIXED = "mixed"  # some nodes certainly old, others certainly new
    UNKNOWN = "unknown"  # every known node agrees, but at least one node is unknown


def nodes_text(nodes: Iterable[int]) -> str:
    """``node 4``, ``nodes 1-3``, ``nodes 1, 3-6``."""
    runs: list[list[int]] = []
    for n in sorted(nodes):
        if runs and n == runs[-1][-1] + 1:
            runs[-1].append(n)
        else:
            runs.append([n])
    parts = [str(r[0]) if len(r) == 1 else f"{r[0]}-{r[-1]}" for r in runs]
    single = len(runs) == 1 and len(runs[0]) == 1
    return ("node " if single else "nodes ") + ", ".join(parts)


def arm_set(holds: Mapping[int, Holds]) -> ArmSet:
    kinds = set(holds.values())
    if {Holds.OLD, Holds.NEW} <= kinds:
        return ArmSet.MIXED
    if Holds.UNKNOWN in kinds:
        return ArmSet.UNKNOWN
    return ArmSet.NEW if kinds == {Holds.NEW} else ArmSet.OLD


def _memory_text(holds: Mapping[int, Holds]) -> str:
    state = arm_set(holds)
    if state in (ArmSet.OLD, ArmSet.NEW):
        return f"the {state.value.upper()} set in every node"
    groups = [(kind, [n for n, h in holds.items() if h is kind]) for kind in Holds]
    present = sorted((g for g in groups if g[1]), key=lambda g: min(g[1]))  # by first node
    parts = [f"{kind.value} in {nodes_text(nodes)}" for kind, nodes in present]
    article = "a MIXED set" if state is ArmSet.MIXED else "an UNKNOWN set"
    return f"{article} ({', '.join(parts)})"


@dataclass(frozen=True)
class WriteOutcome:
    """Per node, what a model write that failed has left behind, in both of a node's memories.

    ``in_use`` is what the node works with now (its object dictionary, RAM); ``stored`` is what it
    comes back with after a power cycle: the non-volatile copy, which only a 0x1010 store changes.
    ``bus_lost``: the bus stopped working, so what could not be rolled back or read is unknown.
    ``rolled_back``: the nodes whose old values were written back and verified.
    """

    in_use: Mapping[int, Holds]
    stored: Mapping[int, Holds]
    bus_lost: bool
    rolled_back: tuple[int, ...] = ()

    @property
    def in_use_set(self) -> ArmSet:
        return arm_set(self.in_use)

    @property
    def stored_set(self) -> ArmSet:
        return arm_set(self.stored)

    @property
    def unchanged(self) -> bool:
        """The arm holds the old set, in use and stored: the write left no trace."""
        return self.in_use_set is ArmSet.OLD and self.stored_set is ArmSet.OLD

    def describe(self) -> str:
        if self.unchanged:
            done = (
                f"previous parameters restored in {nodes_text(self.rolled_back)} and verified"
                if self.rolled_back
                else "nothing was written"
            )
            return f"{done}: the arm holds the OLD set in every node, in use and stored"
        lost = "the bus was lost before the old set could be put back: " if self.bus_lost else ""
        in_use, stored = _memory_text(self.in_use), _memory_text(self.stored)
        if in_use == stored:
            return f"{lost}the arm holds {in_use}, in use and stored"
        return (
            f"{lost}the arm works with {in_use} now; after a power cycle it comes back with "
            f"{stored} (only a store, 0x1010, changes that copy)"
        )

    def to_json(self) -> dict[str, object]:
        return {
            "in_use": self.in_use_set.value,
            "stored": self.stored_set.value,
            "in_use_by_node": {str(n): h.value for n, h in self.in_use.items()},
            "stored_by_node": {str(n): h.value for n, h in self.stored.items()},
            "bus_lost": self.bus_lost,
        }


class ParameterWriteError(BusError, ModelWriteError):
    """Writing the link parameters did not complete; ``outcome`` says what the arm holds now
    (the message says it too)."""

    def __init__(self, node: int | None, detail: str, outcome: WriteOutcome) -> None:
        # Without a node it is an interrupted (or crashed) write, not a fault of "the bus".
        where = "parameter write" if node is None else None
        super().__init__(node, f"{detail}; {outcome.describe()}", where)
        self.outcome = outcome


class LimitError(DriverInputError):
    """A target outside the joints' software limits; refused before anything moved."""

    def __init__(
        self, joint: int, value: float, lower: float, upper: float, unit: str = "deg"
    ) -> None:
        shown = f"{value:.4f}" if unit == "deg" else f"{value:.0f}"
        super().__init__(
            f"joint {joint}: target {shown} {unit} is outside the software limits "
            f"[{lower:g}, {upper:g}] {unit}"
        )
        self.node = joint
