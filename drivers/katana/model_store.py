"""The kinematic model the arm's nodes store (0x2100 link record, 0x2101 stamp, 0x2102
calibration id, 0x2104 model convention, and on the joint nodes 0x2103 joint effects), read, and
written all or nothing: verified by read-back, stored (0x1010), rolled back node by node on any
failure, with an account of what each node holds afterwards.

A joint node whose firmware predates 0x2103 answers it with SDO abort 0x06020000 ("object does
not exist"): its effects read as zero, a model with none (a purely geometric one) is written
without them, and one with any is refused before anything is written.

Every write sets 0x2104 to the arm's own joint convention (``ARM_CONVENTION``). A node that
holds a written model (stamp non-zero) under any other, or without the object (firmware from
before it), holds one an earlier katanad counted from another angle base: reading the model
refuses it (``ModelConventionError``), and a write to a node without the object is refused
before anything is written. A node never written (stamp 0, the factory's nominal model) reads
the same under either.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import NamedTuple

import can
import numpy as np
from canopen.sdo.exceptions import SdoAbortedError

from . import cia402 as od
from .cia402 import ALL_NODES, JOINT_NODES
from .encoding import RECORD_SLOTS, as_real32, check_real32
from .errors import (
    BusError,
    Holds,
    ModelConventionError,
    ParameterWriteError,
    WriteOutcome,
    nodes_text,
)
from .link import NodeLink

#: Values in a joint node's 0x2103 record: compliance (deg per N·m), backlash (deg).
EFFECT_SLOTS = 2
#: The effects of a purely geometric model, and what a node without 0x2103 reads as.
NO_EFFECT_VALUES: tuple[float, float] = (0.0, 0.0)
#: SDO abort code of an object the node does not have (CiA 301).
_ABORT_NO_OBJECT = 0x06020000
#: The joint convention (0x2104) of every model this driver writes: the arm's own.
ARM_CONVENTION = 2


class _NodeModel(NamedTuple):
    """One node's stored model: its five 0x2100 values, stamp (0x2101), calibration id (0x2102),
    on a joint node its two 0x2103 values (the gripper has none: ``()``), and the convention it
    is counted in (0x2104; None: the node has no such object)."""

    record: tuple[float, ...]
    stamp: int
    cal: int
    effects: tuple[float, ...]
    convention: int | None


#: The stamp a node holds while its link record or joint effects are being written (UNSIGNED32
#: max, the year 2106: never a real one). Written first and replaced last, so a node cut off
#: half-way says so.
WRITING_STAMP = 0xFFFFFFFF


@dataclass(frozen=True)
class StoredRecords:
    """What the arm's nodes hold: per node its five 0x2100 values, calibration stamp and id;
    per joint node its 0x2103 joint effects (compliance deg/N·m, backlash deg), REAL32 as stored.

    ``effects_supported`` is False if any joint node has no 0x2103 (firmware from before it):
    its effects read as (0.0, 0.0), and only a model without effects can be written."""

    records: Mapping[int, tuple[float, ...]]
    stamps: dict[int, int]
    calibration_ids: dict[int, int]
    effects: Mapping[int, tuple[float, float]]
    effects_supported: bool

    def mixed(self) -> str | None:
        """None if all six nodes hold one set (one stamp, one calibration id); else what each
        holds. Every write gives all nodes the same stamp and id, so a difference means a write
        that did not complete."""
        groups: dict[tuple[int, int], list[int]] = {}
        for node, stamp in self.stamps.items():
            groups.setdefault((stamp, self.calibration_ids[node]), []).append(node)
        if len(groups) == 1 and WRITING_STAMP not in self.stamps.values():
            return None
        return ", ".join(
            f"{nodes_text(nodes)} stopped part-way through a write"
            if stamp == WRITING_STAMP
            else f"{nodes_text(nodes)} calibration id {cal} (stamp {stamp})"
            for (stamp, cal), nodes in groups.items()
        )


def as_records(records: Mapping[int, Sequence[float]]) -> dict[int, tuple[float, ...]]:
    """Every node's record as the nodes will hold it (REAL32), so a read-back compares exactly.
    Refused (ValueError) before any frame: a node missing, a record of the wrong length, or a
    value a REAL32 cannot hold."""
    if sorted(records) != list(ALL_NODES):
        raise ValueError(f"a model is one record per node {list(ALL_NODES)}, got {sorted(records)}")
    out = {}
    for node in ALL_NODES:
        values = np.asarray(records[node], dtype=float)
        if values.shape != (RECORD_SLOTS,):
            raise ValueError(f"node {node}: a record is {RECORD_SLOTS} values, got {values.shape}")
        check_real32(values, f"node {node} record value")
        out[node] = tuple(float(v) for v in as_real32(values))
    return out


def as_effects(effects: Mapping[int, Sequence[float]] | None) -> dict[int, tuple[float, float]]:
    """Every joint node's 0x2103 values (compliance, backlash) as the nodes will hold them
    (REAL32); None is a model without effects (all zero). Refused (ValueError) before any frame:
    a joint node missing (or the gripper given), a pair of the wrong length, or a value a REAL32
    cannot hold."""
    if effects is None:
        return dict.fromkeys(JOINT_NODES, NO_EFFECT_VALUES)
    if sorted(effects) != list(JOINT_NODES):
        raise ValueError(
            f"joint effects are one pair per joint node {list(JOINT_NODES)}, got {sorted(effects)}"
        )
    out = {}
    for node in JOINT_NODES:
        values = np.asarray(effects[node], dtype=float)
        if values.shape != (EFFECT_SLOTS,):
            raise ValueError(
                f"node {node}: joint effects are {EFFECT_SLOTS} values (compliance, backlash), "
                f"got {values.shape}"
            )
        check_real32(values, f"node {node} joint effect")
        compliance, backlash = (float(v) for v in as_real32(values))
        out[node] = (compliance, backlash)
    return out


class ModelStore:
    """Reads and writes the stored model over one ``NodeLink`` (SDO only: no drive is touched)."""

    def __init__(self, link: NodeLink) -> None:
        self._link = link
        #: Joint nodes found without 0x2103 by their last read (firmware from before it).
        self._without_effects: set[int] = set()

    def _read_node_model(self, node_id: int) -> _NodeModel:
        sdo = self._link.nodes[node_id].sdo
        with self._link.sdo_fault(node_id, "reading the stored model"):
            record = tuple(float(sdo[od.LINK_PARAMETERS][s].raw) for s in range(1, 6))
            effects = self._read_effects(node_id)
            stamp, cal = int(sdo[od.CALIBRATION_STAMP].raw), int(sdo[od.CALIBRATION_ID].raw)
            try:
                convention: int | None = int(sdo[od.MODEL_CONVENTION].raw)
            except SdoAbortedError as exc:
                if exc.code != _ABORT_NO_OBJECT:
                    raise
                convention = None
        return _NodeModel(record, stamp, cal, effects, convention)

    def _read_effects(self, node_id: int) -> tuple[float, ...]:
        """A joint node's 0x2103 values; (0.0, 0.0) from a node without the object (noted in
        ``_without_effects``); () from the gripper, which has none."""
        if node_id not in JOINT_NODES:
            return ()
        sdo = self._link.nodes[node_id].sdo
        try:
            compliance = float(sdo[od.JOINT_EFFECTS][1].raw)
        except SdoAbortedError as exc:
            if exc.code != _ABORT_NO_OBJECT:
                raise
            self._without_effects.add(node_id)
            return NO_EFFECT_VALUES
        self._without_effects.discard(node_id)
        return compliance, float(sdo[od.JOINT_EFFECTS][2].raw)

    def read_model(self) -> StoredRecords:
        """The kinematic model stored in the arm's nodes; ``ModelConventionError`` naming them if
        any node holds a written model under another joint convention than the arm's own."""
        per_node = {n: self._read_node_model(n) for n in ALL_NODES}
        _refuse_other_convention(per_node)
        return _stored_records(per_node, not self._without_effects)

    def write_node_model(
        self,
        node_id: int,
        record: tuple[float, ...],
        stamp: int,
        cal: int,
        current: _NodeModel | None = None,
        effects: tuple[float, ...] | None = None,
        convention: int | None = ARM_CONVENTION,
    ) -> None:
        """Download one node's record, joint effects (a joint node's two 0x2103 values; None:
        zero on a joint, none on the gripper), stamp and id, and verify them by reading back.
        With ``current`` (what the node holds), only what differs is sent; without it, a node
        known to lack 0x2103 is sent no effects (zero is what it reads as). While the record or
        the effects are incomplete the stamp reads ``WRITING_STAMP``. ``convention`` is the
        node's 0x2104 (None: the node has none, nothing is sent)."""
        if effects is None:
            effects = NO_EFFECT_VALUES if node_id in JOINT_NODES else ()
        changed = [
            (od.LINK_PARAMETERS, sub, value)
            for sub, value in enumerate(record, start=1)
            if current is None or current.record[sub - 1] != value
        ]
        was = current.effects if current is not None else None
        if was is None and node_id in self._without_effects:
            was = NO_EFFECT_VALUES
        changed += [
            (od.JOINT_EFFECTS, sub, value)
            for sub, value in enumerate(effects, start=1)
            if was is None or was[sub - 1] != value
        ]
        # The convention becomes the arm's before the stamp leaves what it was, and leaves it (a
        # rollback) only once the old stamp is back: a node cut off at any point never holds a
        # written model under another convention, which a read refuses (no opening the arm then
        # to put it right).
        to_convention = convention is not None and (
            current is None or current.convention != convention
        )
        if to_convention and convention == ARM_CONVENTION:
            self._download(node_id, od.MODEL_CONVENTION, 0, ARM_CONVENTION)
        if changed:
            self._download(node_id, od.CALIBRATION_STAMP, 0, WRITING_STAMP)
        for index, sub, value in changed:
            self._download(node_id, index, sub, value)
        if current is None or current.cal != cal:
            self._download(node_id, od.CALIBRATION_ID, 0, cal)
        if changed or current is None or current.stamp != stamp:
            self._download(node_id, od.CALIBRATION_STAMP, 0, stamp)
        if to_convention and convention != ARM_CONVENTION:
            assert convention is not None
            self._download(node_id, od.MODEL_CONVENTION, 0, convention)
        if self._read_node_model(node_id) != _NodeModel(record, stamp, cal, effects, convention):
            raise BusError(node_id, "read-back differs from what was written")

    def _download(self, node_id: int, index: int, sub: int, value: float) -> None:
        """One SDO download of the stored model (``sub`` 0: a variable), a fault naming it."""
        sdo = self._link.nodes[node_id].sdo
        with self._link.sdo_fault(node_id, f"writing the stored model, 0x{index:04X}:{sub}"):
            if sub:
                sdo[index][sub].raw = value
            else:
                sdo[index].raw = value

    def _store(self, node_id: int) -> None:
        with self._link.sdo_fault(node_id, "store (0x1010)"):
            self._link.nodes[node_id].store()  # type: ignore[no-untyped-call]  # "save", 0x1010:1

    def write_model(
        self,
        records: Mapping[int, Sequence[float]],
        calibration_id: int,
        stamp: int | None = None,
        should_stop: Callable[[], bool] | None = None,
        effects: Mapping[int, Sequence[float]] | None = None,
    ) -> StoredRecords:
        """Write, verify and store every node's record (node -> 5 values) and every joint node's
        effects (joint node -> compliance deg/N·m, backlash deg; None: all zero, a purely
        geometric model, which clears the effects an earlier write left): all or nothing.

        If anything goes wrong before the last node is stored (a node refuses, the bus fails,
        ``should_stop()`` turns true between two nodes, Ctrl-C, a bug), every node changed gets
        its previous values back (stored again if it had been) and ParameterWriteError says what
        the arm holds then, node by node. Non-zero effects on an arm with a joint node without
        0x2103 are a ParameterWriteError naming the node, raised before anything is written.
        Values are stored as REAL32; the returned model is what the arm now holds.
        """
        stored_records = as_records(records)
        stored_effects = as_effects(effects)
        stamp = int(time.time()) if stamp is None else stamp
        if stamp == WRITING_STAMP:
            raise ValueError(f"stamp 0x{WRITING_STAMP:X} is reserved: it marks a write under way")
        target = {
            n: _NodeModel(
                stored_records[n], stamp, calibration_id, stored_effects.get(n, ()), ARM_CONVENTION
            )
            for n in ALL_NODES
        }
        in_use = dict.fromkeys(ALL_NODES, Holds.OLD)
        stored = dict.fromkeys(ALL_NODES, Holds.OLD)
        before: dict[int, _NodeModel] = {}
        try:
            for node_id in ALL_NODES:
                before[node_id] = self._read_node_model(node_id)
            self._refuse_effects_without_object(stored_effects)
            _refuse_without_convention(before)
            for node_id in ALL_NODES:
                _stop_if(should_stop)
                in_use[node_id] = Holds.UNKNOWN
                self._write_node(node_id, target[node_id], current=before[node_id])
                in_use[node_id] = Holds.NEW
            for node_id in ALL_NODES:
                _stop_if(should_stop)
                self._store_tracked(node_id, stored, Holds.NEW)
        except BaseException as exc:  # whatever it was, never leave a mixed set behind
            outcome = self._restore(before, target, in_use, stored, _lost_link(exc))
            if not isinstance(exc, Exception | KeyboardInterrupt):  # SystemExit and the like
                raise
            if isinstance(exc, BusError):
                node, detail = exc.node, exc.detail
            elif isinstance(exc, _Stopped | KeyboardInterrupt):
                node, detail = None, "interrupted"
            else:
                node, detail = None, f"failed: {exc!r}"
            raise ParameterWriteError(node, detail, outcome) from exc
        # Every node was read back equal to its target: no need to ask the bus again.
        return _stored_records(target, not self._without_effects)

    def _write_node(self, node_id: int, model: _NodeModel, current: _NodeModel) -> None:
        self.write_node_model(
            node_id,
            model.record,
            model.stamp,
            model.cal,
            current=current,
            effects=model.effects,
            convention=model.convention,
        )

    def _refuse_effects_without_object(self, effects: Mapping[int, tuple[float, float]]) -> None:
        """A BusError naming the joint nodes without 0x2103 if the model has any non-zero
        effect (they were read just before: nothing has been written yet)."""
        lacking = sorted(self._without_effects)
        given = [n for n in JOINT_NODES if effects[n] != NO_EFFECT_VALUES]
        if lacking and given:
            raise BusError(
                lacking[0],
                f"{nodes_text(lacking)} {'has' if len(lacking) == 1 else 'have'} no joint-effects "
                f"object 0x{od.JOINT_EFFECTS:04X} (firmware from before it), so this arm holds "
                "no joint effects: only a model without them can be written, not one with "
                f"effects on {nodes_text(given)}",
            )

    def _store_tracked(self, node_id: int, stored: dict[int, Holds], result: Holds) -> None:
        """Store the node; ``stored[node_id]`` becomes ``result`` once it confirms, stays as it
        was if it refuses (an SDO abort: nothing stored), and is unknown if the bus fails before
        its answer (the store may or may not have happened)."""
        was, stored[node_id] = stored[node_id], Holds.UNKNOWN
        try:
            self._store(node_id)
        except BusError as exc:
            if isinstance(exc.__cause__, SdoAbortedError):
                stored[node_id] = was
            raise
        stored[node_id] = result

    def _restore(
        self,
        before: Mapping[int, _NodeModel],
        target: Mapping[int, _NodeModel],
        in_use: dict[int, Holds],
        stored: dict[int, Holds],
        lost: bool,
    ) -> WriteOutcome:
        """Put ``before`` back into every node the write changed (or may have), store it again
        where a store was tried, and account for each node as it goes: ``in_use``/``stored`` end
        as what is known of the node afterwards. Stops at the first sign that the bus itself is
        gone (every further node would only cost its timeouts)."""
        rolled_back = []
        for node_id in ALL_NODES:
            if in_use[node_id] is Holds.OLD and stored[node_id] is Holds.OLD:
                continue  # not touched
            try:
                current = self._read_node_model(node_id)
                lost = False
                if current != before[node_id]:  # else it refused, or was never reached
                    in_use[node_id] = Holds.UNKNOWN
                    self._write_node(node_id, before[node_id], current=current)
                    rolled_back.append(node_id)
                in_use[node_id] = Holds.OLD
                if stored[node_id] is not Holds.OLD:
                    self._store_tracked(node_id, stored, Holds.OLD)
            except BusError as exc:
                lost = _lost_link(exc)
                if lost:
                    break
                # The node refused its rollback but the bus works: ask it what it holds now.
                in_use[node_id] = self._holds(node_id, before[node_id], target[node_id])
        return WriteOutcome(dict(in_use), dict(stored), lost, tuple(rolled_back))

    def _holds(self, node_id: int, old: _NodeModel, new: _NodeModel) -> Holds:
        try:
            current = self._read_node_model(node_id)
        except BusError:
            return Holds.UNKNOWN
        return Holds.OLD if current == old else Holds.NEW if current == new else Holds.UNKNOWN


def _refuse_other_convention(per_node: Mapping[int, _NodeModel]) -> None:
    """``ModelConventionError`` naming every node that holds a written model (stamp non-zero)
    not counted in the arm's own joint convention, and what its 0x2104 says."""
    found: dict[int | None, list[int]] = {}
    for node, model in per_node.items():
        if model.stamp != 0 and model.convention != ARM_CONVENTION:
            found.setdefault(model.convention, []).append(node)
    if not found:
        return
    nodes = sorted(n for group in found.values() for n in group)
    held = ", ".join(
        f"absent on {nodes_text(group)} (firmware from before it)"
        if convention is None
        else f"{convention} on {nodes_text(group)}"
        for convention, group in found.items()
    )
    raise ModelConventionError(
        nodes,
        f"{'holds' if len(nodes) == 1 else 'hold'} a model stored under katanad's old joint "
        f"convention (model convention 0x{od.MODEL_CONVENTION:04X}: {held}; the arm's own is "
        f"{ARM_CONVENTION}): its joint zeros theta1..theta5 are counted from another angle base, "
        "and read as this convention's they would put every joint off; refused: a model the old "
        "katanad stored cannot be converted exactly to the arm's convention, so this katanad "
        "does not convert it",
    )


def _refuse_without_convention(before: Mapping[int, _NodeModel]) -> None:
    """A BusError naming the nodes without 0x2104 (read just before: nothing has been written
    yet): a model stored there would read back as one under the old convention."""
    lacking = sorted(n for n, model in before.items() if model.convention is None)
    if lacking:
        raise BusError(
            lacking[0],
            f"{nodes_text(lacking)} {'has' if len(lacking) == 1 else 'have'} no model-convention "
            f"object 0x{od.MODEL_CONVENTION:04X} (firmware from before it): a model stored there "
            "would read back as one under katanad's old joint convention; update the firmware "
            "first",
        )


def _stored_records(per_node: Mapping[int, _NodeModel], effects_supported: bool) -> StoredRecords:
    return StoredRecords(
        {n: m.record for n, m in per_node.items()},
        {n: m.stamp for n, m in per_node.items()},
        {n: m.cal for n, m in per_node.items()},
        {n: (per_node[n].effects[0], per_node[n].effects[1]) for n in JOINT_NODES},
        effects_supported,
    )


class _Stopped(Exception):  # noqa: N818 - a request, not an error
    """``should_stop()`` asked a model write to stop."""


def _stop_if(should_stop: Callable[[], bool] | None) -> None:
    if should_stop is not None and should_stop():
        raise _Stopped


def _lost_link(exc: BaseException) -> bool:
    """Whether ``exc`` comes from the link to the bus failing (a socket error, python-can's
    CanError), not from a node refusing or not answering."""
    seen: BaseException | None = exc
    while seen is not None:
        if isinstance(seen, OSError | can.CanError):
            return True
        seen = seen.__cause__  # raise ... from: the driver's own wrapping, never a bystander
    return False
