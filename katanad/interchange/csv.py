"""The measurement CSV (docs/ARCHITECTURE.md §4): read with every error naming file, row, column.

Header required: ``q1,q2,q3,q4,q5,x,y,z``; optional ``phi,theta,psi`` (all three or none),
``pose_id`` and ``split`` (``calib`` / ``valid``). Rows are numbered as a spreadsheet shows them:
the header is row 1.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from katanad.calibration.problem import Measurements
from katanad.errors import InputError
from katanad.kinematics.model import JOINT_LIMITS, FloatArray

JOINT_COLUMNS = ("q1", "q2", "q3", "q4", "q5")
POSITION_COLUMNS = ("x", "y", "z")
ORIENTATION_COLUMNS = ("phi", "theta", "psi")
SPLITS = ("calib", "valid")


@dataclass(frozen=True)
class MeasurementTable:
    """The poses of a file and, per pose, its ``split`` label ('' where the column is absent)."""

    measurements: Measurements
    split: tuple[str, ...]


def _number(path: Path, row: int, column: str, text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise InputError(
            f"{path}: row {row}, column {column}: expected a number, got {text!r}"
        ) from None
    if not math.isfinite(value):
        raise InputError(
            f"{path}: row {row}, column {column}: expected a finite number, got {text!r}"
        )
    return value


Row = tuple[int, dict[str, str]]


def _load(path: Path, required: tuple[str, ...]) -> tuple[list[str], list[Row]]:
    """Header and non-empty data rows (with their spreadsheet row numbers) of a CSV file."""
    try:
        with path.open(newline="", encoding="utf-8") as handle:
            rows = list(csv.reader(handle))
    except OSError as exc:
        raise InputError(f"{path}: cannot read: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise InputError(f"{path}: not a text (UTF-8) CSV file") from None
    except csv.Error as exc:
        raise InputError(f"{path}: malformed CSV: {exc}") from None
    if not rows:
        raise InputError(f"{path}: empty file; expected a header with {','.join(required)}")
    header = [h.strip() for h in rows[0]]
    missing = [c for c in required if c not in header]
    if missing:
        raise InputError(f"{path}: row 1 (header): missing column(s) {', '.join(missing)}")
    duplicated = sorted({h for h in header if header.count(h) > 1})
    if duplicated:
        raise InputError(f"{path}: row 1 (header): duplicated column(s) {', '.join(duplicated)}")
    data: list[Row] = []
    for number, cells in enumerate(rows[1:], start=2):
        if not any(c.strip() for c in cells):
            continue
        if len(cells) != len(header):
            raise InputError(f"{path}: row {number}: {len(cells)} cells, header has {len(header)}")
        data.append(
            (number, {name: cell.strip() for name, cell in zip(header, cells, strict=True)})
        )
    if not data:
        raise InputError(f"{path}: no data rows after the header")
    return header, data


def _joints(path: Path, number: int, value: dict[str, str]) -> list[float]:
    joints = [_number(path, number, c, value[c]) for c in JOINT_COLUMNS]
    for j, (angle, (lo, hi)) in enumerate(zip(joints, JOINT_LIMITS, strict=True)):
        if not lo <= angle <= hi:
            raise InputError(
                f"{path}: row {number}, column {JOINT_COLUMNS[j]}: {angle:g} deg is outside "
                f"the joint limits [{lo:g}, {hi:g}]"
            )
    return joints


def read_joint_angles(path: Path) -> FloatArray:
    """Only the ``q1..q5`` columns of a pose CSV (other columns are ignored)."""
    _, rows = _load(path, JOINT_COLUMNS)
    return np.array([_joints(path, number, value) for number, value in rows])


def read_measurements(path: Path) -> MeasurementTable:
    """Parse and validate a measurement CSV."""
    header, rows = _load(path, JOINT_COLUMNS + POSITION_COLUMNS)
    orientation = [c for c in ORIENTATION_COLUMNS if c in header]
    if orientation and len(orientation) != 3:
        raise InputError(
            f"{path}: row 1 (header): orientation needs all of phi, theta, psi, "
            f"got {', '.join(orientation)}"
        )
    q, pos, ori, ids, split = [], [], [], [], []
    for number, value in rows:
        q.append(_joints(path, number, value))
        pos.append([_number(path, number, c, value[c]) for c in POSITION_COLUMNS])
        if orientation:
            ori.append([_number(path, number, c, value[c]) for c in ORIENTATION_COLUMNS])
        ids.append(value.get("pose_id") or str(number - 1))
        label = value.get("split", "")
        if label not in (*SPLITS, ""):
            raise InputError(
                f"{path}: row {number}, column split: expected calib or valid, got {label!r}"
            )
        split.append(label)
    duplicate_ids = sorted({i for i in ids if ids.count(i) > 1})
    if duplicate_ids:
        raise InputError(f"{path}: column pose_id: duplicated id(s) {', '.join(duplicate_ids[:5])}")
    measurements = Measurements(
        np.array(q), np.array(pos), np.array(ori) if orientation else None, tuple(ids)
    )
    return MeasurementTable(measurements, tuple(split))


def write_measurements(path: Path, data: Measurements, split: tuple[str, ...] = ()) -> None:
    """Write poses as the section 5 CSV (with orientation, ids and split when present)."""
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
