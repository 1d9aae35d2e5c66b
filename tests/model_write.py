"""Helpers for the write-back fault tests: where a model write is on the wire, what the arm
really holds (read by a plain canopen client, not by the driver under test), and whether what
katanad claimed about it is true."""

from __future__ import annotations

import functools
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import NamedTuple

import canopen
import numpy as np
import yaml
from plain_canopen import plain_network
from tcp_cut import CutPoint

from katanad.arm.canopen_arm import CanopenArm
from katanad.arm.coding import SOFT_LIMITS_COUNTS, as_stored, link_records
from katanad.drivers.katana import cia402 as od
from katanad.drivers.katana.arm import KatanaArm
from katanad.drivers.katana.cia402 import ALL_NODES, JOINT_NODES
from katanad.drivers.katana.config import ArmSettings, BusConfig
from katanad.drivers.katana.encoding import as_real32
from katanad.drivers.katana.errors import Holds
from katanad.kinematics.model import N_PARAMETERS, NOMINAL, FloatArray
from katanad.protocols.katana450 import eds_for_node

#: One node's model: its five 0x2100 values, stamp, calibration id and, on a joint node, its two
#: 0x2103 joint effects (compliance, backlash; () on the gripper).
NodeModel = tuple[tuple[float, ...], int, int, tuple[float, ...]]
#: Joint node -> (compliance deg/N·m, backlash deg), as the driver takes and the nodes hold them.
Effects = Mapping[int, tuple[float, float]]

# Two sets that differ in every parameter, so every node's record changes whichever is written.
SET_A = as_stored(NOMINAL + np.linspace(0.01, 0.05, N_PARAMETERS))
SET_B = as_stored(NOMINAL - np.linspace(0.02, 0.06, N_PARAMETERS))


def effects_of(values: Sequence[float]) -> dict[int, tuple[float, float]]:
    """Joint node -> (compliance, backlash) from 10 values (compliance 1-5, backlash 1-5), as
    the nodes hold them (REAL32)."""
    v = as_real32(values)
    return {j: (float(v[j - 1]), float(v[4 + j])) for j in JOINT_NODES}


# And two sets of joint effects that differ in every value (deg/N·m, deg).
EFFECTS_A = effects_of([0.004, 0.011, 0.009, 0.007, 0.002, 0.05, 0.08, 0.06, 0.04, 0.03])
EFFECTS_B = effects_of([0.003, 0.013, 0.008, 0.006, 0.001, 0.07, 0.09, 0.05, 0.02, 0.01])


def socketcand_arm(port: int) -> CanopenArm:
    """The arm on the socketcand bus at 127.0.0.1:``port``, opened by ``with`` (250 ms
    heartbeats: a loaded 2-core machine can stall a process for a few hundred ms)."""
    options = {"host": "127.0.0.1", "port": port}
    return CanopenArm(
        BusConfig("socketcand", "can0", options=options), ArmSettings(heartbeat_ms=250)
    )


def socketcand_driver(port: int) -> KatanaArm:
    """The motor-bus driver itself (records and joint effects, no model coding) on the
    socketcand bus at 127.0.0.1:``port``, opened by ``with``; settings as ``socketcand_arm``."""
    options = {"host": "127.0.0.1", "port": port}
    return KatanaArm(
        BusConfig("socketcand", "can0", options=options),
        SOFT_LIMITS_COUNTS,
        ArmSettings(heartbeat_ms=250),
    )


def socketcand_plan(path: Path, port: int, robot: str, **sections: dict[str, object]) -> Path:
    """A plan file whose bus is the socketcand bus at 127.0.0.1:``port``."""
    bus = {"kind": "can", "interface": "socketcand", "channel": "can0", "host": "127.0.0.1"}
    doc: dict[str, object] = {
        "robot": robot,
        "bus": bus | {"port": port, "heartbeat_ms": 250},
        "zenoh": {"enabled": False},
    }
    path.write_text(yaml.safe_dump(doc | sections), encoding="utf-8")
    return path


# python-can's socketcand client writes "< send 601 8 23 1 21 0 ff ff ff ff >".
_SEND = re.compile(rb"< send ([0-9A-F]{3}) [0-9A-F]+((?: [0-9a-f]{1,2})*) >")
_MODEL_OBJECTS = (
    od.LINK_PARAMETERS,
    od.CALIBRATION_STAMP,
    od.CALIBRATION_ID,
    od.JOINT_EFFECTS,
    od.MODEL_CONVENTION,
)


class Request(NamedTuple):
    """An SDO request in the client's bytes: where it is, to which node, object and command."""

    start: int
    end: int
    node: int
    index: int
    command: int


def sdo_requests(data: bytes) -> list[Request]:
    out = []
    for m in _SEND.finditer(data):
        node = int(m[1], 16) - 0x600
        if node in ALL_NODES:
            payload = [int(b, 16) for b in m[2].split()]
            out.append(Request(m.start(), m.end(), node, payload[1] | payload[2] << 8, payload[0]))
    return out


def model_write_requests(data: bytes) -> list[Request]:
    """The SDO requests from the first download into the model objects (0x2100-0x2104) on:
    the part of a model write that changes the arm (its reads of the old set come before)."""
    requests = sdo_requests(data)
    first = next(
        (
            i
            for i, r in enumerate(requests)
            if r.index in _MODEL_OBJECTS and r.command & 0xE0 == 0x20
        ),
        None,
    )
    return [] if first is None else requests[first:]


def at_model_request(
    k: int, after: bool, node: int | None = None, index: int | None = None
) -> CutPoint:
    """The point just after (or just before) the k-th request (1-based) of a model write,
    counting only those to ``node`` / ``index`` if given."""

    def where(data: bytes) -> int | None:
        requests = [
            r
            for r in model_write_requests(data)
            if node in (None, r.node) and index in (None, r.index)
        ]
        if len(requests) < k:
            return None
        return requests[k - 1].end if after else requests[k - 1].start

    return where


@functools.cache
def _dictionary(node: int) -> canopen.ObjectDictionary:
    """A node's object dictionary from its EDS, parsed once (about 15 ms a node): ``observe``
    only reads values through it."""
    return canopen.import_od(str(eds_for_node(node)), node)


def observe(port: int) -> dict[int, NodeModel]:
    """What every node works with now (RAM), read over socketcand by a plain canopen client."""
    network = plain_network()
    nodes = {n: network.add_node(n, _dictionary(n)) for n in ALL_NODES}
    network.connect(interface="socketcand", channel="can0", host="127.0.0.1", port=port)
    try:
        out = {}
        for n, node in nodes.items():
            sdo = node.sdo
            record = tuple(float(sdo[od.LINK_PARAMETERS][s].raw) for s in range(1, 6))
            effects = (
                tuple(float(sdo[od.JOINT_EFFECTS][s].raw) for s in (1, 2))
                if n in JOINT_NODES
                else ()
            )
            stamp, cal = int(sdo[od.CALIBRATION_STAMP].raw), int(sdo[od.CALIBRATION_ID].raw)
            out[n] = (record, stamp, cal, effects)
        return out
    finally:
        network.disconnect()


def targets(
    params: FloatArray, stamp: int, cal: int, effects: Effects | None = None
) -> dict[int, NodeModel]:
    """What every node holds after writing ``params`` with ``effects`` (None: none, all zero)."""
    records = link_records(np.asarray(params, dtype=float))
    pairs: Effects = effects if effects is not None else dict.fromkeys(JOINT_NODES, (0.0, 0.0))
    return {n: (records[n], stamp, cal, tuple(pairs.get(n, ()))) for n in ALL_NODES}


def check_claim(
    what: str,
    claimed: Mapping[int, Holds],
    actual: Mapping[int, NodeModel],
    before: Mapping[int, NodeModel],
    target: Mapping[int, NodeModel],
) -> None:
    """Every node claimed old holds exactly its old model, every node claimed new the new one."""
    for n in ALL_NODES:
        if claimed[n] is Holds.OLD:
            assert actual[n] == before[n], f"{what}: node {n} claimed old, holds {actual[n]}"
        elif claimed[n] is Holds.NEW:
            assert actual[n] == target[n], f"{what}: node {n} claimed new, holds {actual[n]}"


_EVERY = re.compile(r"the (OLD|NEW) set in every node")
_SOME = re.compile(r"(?:a MIXED|an UNKNOWN) set \(([^)]*)\)")


def _nodes(text: str) -> list[int]:
    out: list[int] = []
    for piece in text.split(","):
        low, _, high = piece.strip().partition("-")
        out += range(int(low), int(high or low) + 1)
    return out


def parse_memory(text: str) -> dict[int, Holds]:
    """A ``the OLD set in every node`` / ``a MIXED set (new in nodes 1-3, ...)`` phrase."""
    every = _EVERY.match(text)
    if every:
        return dict.fromkeys(ALL_NODES, Holds(every[1].lower()))
    some = _SOME.match(text)
    assert some, text
    # "new in nodes 1-2, unknown in node 3, old in nodes 4, 6"
    pieces = re.split(r"(old|new|unknown) in nodes? ", some[1])[1:]
    holds = {
        n: Holds(kind)
        for kind, nodes in zip(pieces[::2], pieces[1::2], strict=True)
        for n in _nodes(nodes.strip().rstrip(","))
    }
    assert sorted(holds) == list(ALL_NODES), text
    return holds


def parse_claims(message: str) -> tuple[dict[int, Holds], dict[int, Holds]]:
    """(in use, stored) as a ParameterWriteError's message states them."""
    same = re.search(r"the arm holds (.*?), in use and stored", message)
    if same:
        holds = parse_memory(same[1])
        return holds, holds
    split = re.search(
        r"the arm works with (.*?) now; after a power cycle it comes back with (.*) \(only a store",
        message,
    )
    assert split, message
    return parse_memory(split[1]), parse_memory(split[2])
