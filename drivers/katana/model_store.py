"""The kinematic model the arm's nodes store (0x2100 link record, 0x2101 stamp, 0x2102
calibration id), read, and written all or nothing: verified by read-back, stored (0x1010), rolled
back node by node on any failure, with an account of what each node holds afterwards.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import can
import numpy as np
from canopen.sdo.exceptions import SdoAbortedError

from . import cia402 as od
from .cia402 import ALL_NODES
from .encoding import RECORD_SLOTS, as_real32, check_real32
from .errors import BusError, Holds, ParameterWriteError, WriteOutcome, nodes_text
from .link import NodeLink

#: One node's stored model: its five 0x2100 values, stamp (0x2101) and calibration id (0x2102).
_NodeModel = tuple[tuple[float, ...], int, int]


#: The stamp a node holds while its link record is being written (UNSIGNED32 max, the year 2106:
#: never a real one). Written first and replaced last, so a node cut off half-way says so.
WRITING_STAMP = 0xFFFFFFFF


@dataclass(frozen=True)
class StoredRecords:
    """What the arm's nodes hold: per node its five 0x2100 values, calibration stamp and id."""

    records: Mapping[int, tuple[float, ...]]
    stamps: dict[int, int]
    calibration_ids: dict[int, int]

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


class ModelStore:
    """Reads and writes the stored model over one ``NodeLink`` (SDO only: no drive is touched)."""

    def __init__(self, link: NodeLink) -> None:
        self._link = link

    def _read_node_model(self, node_id: int) -> _NodeModel:
        sdo = self._link.nodes[node_id].sdo
        with self._link.sdo_fault(node_id, "reading link parameters"):
            record = tuple(float(sdo[od.LINK_PARAMETERS][s].raw) for s in range(1, 6))
            return record, int(sdo[od.CALIBRATION_STAMP].raw), int(sdo[od.CALIBRATION_ID].raw)

    def read_model(self) -> StoredRecords:
        """The kinematic model stored in the arm's nodes."""
        per_node = {n: self._read_node_model(n) for n in ALL_NODES}
        return StoredRecords(
            {n: v[0] for n, v in per_node.items()},
            {n: v[1] for n, v in per_node.items()},
            {n: v[2] for n, v in per_node.items()},
        )

    def write_node_model(
        self,
        node_id: int,
        record: tuple[float, ...],
        stamp: int,
        cal: int,
        current: _NodeModel | None = None,
    ) -> None:
        """Download one node's record, stamp and id, and verify them by reading back. With
        ``current`` (what the node holds), only what differs is sent. While the record is
        incomplete the stamp reads ``WRITING_STAMP``."""
        sdo = self._link.nodes[node_id].sdo
        changed = [
            (sub, value)
            for sub, value in enumerate(record, start=1)
            if current is None or current[0][sub - 1] != value
        ]
        with self._link.sdo_fault(node_id, "writing link parameters"):
            if changed:
                sdo[od.CALIBRATION_STAMP].raw = WRITING_STAMP
            for sub, value in changed:
                sdo[od.LINK_PARAMETERS][sub].raw = value
            if current is None or current[2] != cal:
                sdo[od.CALIBRATION_ID].raw = cal
            if changed or current is None or current[1] != stamp:
                sdo[od.CALIBRATION_STAMP].raw = stamp
        if self._read_node_model(node_id) != (record, stamp, cal):
            raise BusError(node_id, "read-back differs from what was written")

    def _store(self, node_id: int) -> None:
        with self._link.sdo_fault(node_id, "store (0x1010)"):
            self._link.nodes[node_id].store()  # type: ignore[no-untyped-call]  # "save", 0x1010:1

    def write_model(
        self,
        records: Mapping[int, Sequence[float]],
        calibration_id: int,
        stamp: int | None = None,
        should_stop: Callable[[], bool] | None = None,
    ) -> StoredRecords:
        """Write, verify and store every node's record (node -> 5 values): all or nothing.

        If anything goes wrong before the last node is stored (a node refuses, the bus fails,
        ``should_stop()`` turns true between two nodes, Ctrl-C, a bug), every node changed gets
        its previous values back (stored again if it had been) and ParameterWriteError says what
        the arm holds then, node by node. Values are stored as REAL32; the returned model is what
        the arm now holds.
        """
        stored_records = as_records(records)
        stamp = int(time.time()) if stamp is None else stamp
        if stamp == WRITING_STAMP:
            raise ValueError(f"stamp 0x{WRITING_STAMP:X} is reserved: it marks a write under way")
        target = {n: (stored_records[n], stamp, calibration_id) for n in ALL_NODES}
        in_use = dict.fromkeys(ALL_NODES, Holds.OLD)
        stored = dict.fromkeys(ALL_NODES, Holds.OLD)
        before: dict[int, _NodeModel] = {}
        try:
            for node_id in ALL_NODES:
                before[node_id] = self._read_node_model(node_id)
            for node_id in ALL_NODES:
                _stop_if(should_stop)
                in_use[node_id] = Holds.UNKNOWN
                self.write_node_model(node_id, *target[node_id], current=before[node_id])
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
        return StoredRecords(
            stored_records,
            dict.fromkeys(ALL_NODES, stamp),
            dict.fromkeys(ALL_NODES, calibration_id),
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
                    self.write_node_model(node_id, *before[node_id], current=current)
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
