"""The measurement CSV (docs/ARCHITECTURE.md §4): read with every error naming file, row, column.

Header required: ``q1,q2,q3,q4,q5,x,y,z``; optional ``phi,theta,psi`` (all three or none),
``pose_id`` and ``split`` (``calib`` / ``valid``). Rows are numbered as a spreadsheet shows them:
the header is row 1.
"""

from __future__ import annotations

import csv
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from katanad.arm.coding import STOCK_LIMITS_DEG
from katanad.calibration.problem import Measurements
from katanad.errors import InputError, clip
from katanad.kinematics.model import FloatArray

JOINT_COLUMNS = ("q1", "q2", "q3", "q4", "q5")
POSITION_COLUMNS = ("x", "y", "z")
ORIENTATION_COLUMNS = ("phi", "theta", "psi")
SPLITS = ("calib", "valid")


@dataclass(frozen=True)
class MeasurementTable:
    """The poses of a file and, per pose, its ``split`` label ('' where the column is absent)."""

    measurements: Measurements
    split: tuple[str, ...]


_SEPARATORS = {";": "semicolons", "\t": "tabs", "|": "bars"}


@dataclass(frozen=True)
class _Columns:
    """The data rows of a file by column: cells as text, and each row's spreadsheet number."""

    path: Path
    names: tuple[str, ...]
    row_numbers: tuple[int, ...]
    cells: dict[str, tuple[str, ...]]

    def text(self, name: str) -> tuple[str, ...]:
        """A column's cells, stripped; a missing optional column reads as empty cells."""
        if name not in self.cells:
            return ("",) * len(self.row_numbers)
        return tuple(c.strip() for c in self.cells[name])


def _load(path: Path, required: tuple[str, ...]) -> _Columns:
    """The header and non-empty data rows of a CSV file, by column."""
    try:
        # utf-8-sig: a spreadsheet's byte-order mark is not part of the first column's name.
        with path.open(newline="", encoding="utf-8-sig") as handle:
            rows = list(csv.reader(handle))
    except OSError as exc:
        raise InputError(f"{path}: cannot read: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise InputError(f"{path}: not a text (UTF-8) CSV file") from None
    except csv.Error as exc:
        raise InputError(f"{path}: malformed CSV: {exc}") from None
    if not rows:
        raise InputError(f"{path}: empty file; expected a header with {','.join(required)}")
    header = tuple(h.strip() for h in rows[0])
    missing = [c for c in required if c not in header]
    if missing:
        first = rows[0][0] if rows[0] else ""
        separator = next((name for s, name in _SEPARATORS.items() if s in first), None)
        if len(header) == 1 and separator is not None:
            raise InputError(
                f"{path}: row 1 (header): the columns are separated by {separator}; "
                "katanad reads comma-separated CSV (q1,q2,q3,q4,q5,x,y,z)"
            )
        raise InputError(f"{path}: row 1 (header): missing column(s) {', '.join(missing)}")
    duplicated = sorted(name for name, n in Counter(header).items() if n > 1)
    if duplicated:
        raise InputError(f"{path}: row 1 (header): duplicated column(s) {', '.join(duplicated)}")
    numbers, kept = [], []
    for number, cells in enumerate(rows[1:], start=2):
        if not "".join(cells).strip():
            continue  # a blank line
        if len(cells) != len(header):
            raise InputError(f"{path}: row {number}: {len(cells)} cells, header has {len(header)}")
        numbers.append(number)
        kept.append(cells)
    if not kept:
        raise InputError(f"{path}: no data rows after the header")
    return _Columns(
        path, header, tuple(numbers), dict(zip(header, zip(*kept, strict=True), strict=True))
    )


def _cell_number(table: _Columns, name: str, number: int, cell: str) -> float:
    try:
        return float(cell)
    except ValueError:
        raise InputError(
            f"{table.path}: row {number}, column {name}: expected a number, "
            f"got {clip(cell.strip())!r}"
        ) from None


def _column_numbers(table: _Columns, name: str) -> FloatArray:
    """A column as finite numbers; the first bad cell is named by row and column. numpy converts
    the column at once (whitespace around a number is fine), so a 400k-row file reads in seconds."""
    cells = table.cells[name]
    try:
        values: FloatArray = np.array(cells, dtype=float)
    except ValueError:  # some cell is not a number: convert cell by cell to name the first
        values = np.array(
            [_cell_number(table, name, n, c) for n, c in zip(table.row_numbers, cells, strict=True)]
        )
    bad = ~np.isfinite(values)
    if bad.any():
        r = int(np.argmax(bad))
        raise InputError(
            f"{table.path}: row {table.row_numbers[r]}, column {name}: expected a finite number, "
            f"got {clip(cells[r].strip())!r}"
        )
    return values


def _numbers(table: _Columns, columns: tuple[str, ...]) -> FloatArray:
    """The ``columns`` as an array (rows, columns) of finite numbers."""
    return np.stack([_column_numbers(table, name) for name in columns], axis=1)


def _joints(table: _Columns, limits_deg: FloatArray) -> FloatArray:
    q = _numbers(table, JOINT_COLUMNS)
    outside = (q < limits_deg[:, 0]) | (q > limits_deg[:, 1])
    if outside.any():
        r, j = np.argwhere(outside)[0]
        lo, hi = limits_deg[j]
        raise InputError(
            f"{table.path}: row {table.row_numbers[r]}, column {JOINT_COLUMNS[j]}: "
            f"{q[r, j]:g} deg is outside the joint limits [{lo:g}, {hi:g}]"
        )
    return q


@dataclass(frozen=True)
class PoseList:
    """A pose CSV's joint angles (N, 5, model degrees) and each one's row in the file."""

    q_deg: FloatArray
    rows: tuple[int, ...]


def read_pose_list(path: Path, limits_deg: FloatArray, max_rows: int | None = None) -> PoseList:
    """Only the ``q1..q5`` columns of a pose CSV (other columns are ignored), each inside the
    joint limits ``limits_deg`` (5, 2) of the arm the poses are for; more than ``max_rows``
    poses are refused."""
    table = _load(path, JOINT_COLUMNS)
    if max_rows is not None and len(table.row_numbers) > max_rows:
        raise InputError(
            f"{path}: {len(table.row_numbers)} poses; a pose list holds at most {max_rows} "
            f"(row {table.row_numbers[max_rows]} is the first beyond)"
        )
    return PoseList(_joints(table, np.asarray(limits_deg, dtype=float)), table.row_numbers)


def read_joint_angles(path: Path, limits_deg: FloatArray) -> FloatArray:
    """The joint angles of a pose CSV (``read_pose_list``)."""
    return read_pose_list(path, limits_deg).q_deg


def read_measurements(path: Path) -> MeasurementTable:
    """Parse and validate a measurement CSV (its joint angles inside a stock arm's ranges: the
    file does not say which arm measured it)."""
    table = _load(path, JOINT_COLUMNS + POSITION_COLUMNS)
    orientation = [c for c in ORIENTATION_COLUMNS if c in table.names]
    if orientation and len(orientation) != 3:
        raise InputError(
            f"{path}: row 1 (header): orientation needs all of phi, theta, psi, "
            f"got {', '.join(orientation)}"
        )
    q = _joints(table, STOCK_LIMITS_DEG)
    position = _numbers(table, POSITION_COLUMNS)
    angles = _numbers(table, ORIENTATION_COLUMNS) if orientation else None
    ids = [
        given or str(number - 1)
        for given, number in zip(table.text("pose_id"), table.row_numbers, strict=True)
    ]
    split = table.text("split")
    for label, number in zip(split, table.row_numbers, strict=True):
        if label not in (*SPLITS, ""):
            raise InputError(
                f"{path}: row {number}, column split: expected calib or valid, got {clip(label)!r}"
            )
    duplicate_ids = sorted(i for i, n in Counter(ids).items() if n > 1)
    if duplicate_ids:
        raise InputError(f"{path}: column pose_id: duplicated id(s) {', '.join(duplicate_ids[:5])}")
    measurements = Measurements(q, position, angles, tuple(ids))
    return MeasurementTable(measurements, split)


def write_measurements(path: Path, data: Measurements, split: tuple[str, ...] = ()) -> None:
    """Write poses as the measurement CSV (with orientation, ids and split when present)."""
    header = ["pose_id", *JOINT_COLUMNS, *POSITION_COLUMNS]
    if data.orientation_deg is not None:
        header += ORIENTATION_COLUMNS
    if split:
        header.append("split")
    try:
        handle = path.open("w", newline="", encoding="utf-8")
    except OSError as exc:
        raise InputError(f"{path}: cannot write: {exc.strerror or exc}") from None
    with handle:
        writer = csv.writer(handle)
        writer.writerow(header)
        for i in range(len(data)):
            row = [
                data.pose_id[i],
                *(f"{v:.6f}" for v in data.q_deg[i]),
                *(f"{v:.6f}" for v in data.position_mm[i]),
            ]
            if data.orientation_deg is not None:
                row += [f"{v:.6f}" for v in data.orientation_deg[i]]
            if split:
                row.append(split[i])
            writer.writerow(row)
