"""The measured-pose record (topic ``/campaign/poses``, schema ``katanad.CampaignPose``).

The one place its shape lives: the runner writes ``PoseRecord.to_json()``, the reader parses with
``PoseRecord.from_json()``, which checks every field the schema constrains and names the one
that is wrong.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from katanad.arm import JointState
from katanad.arm.coding import STOCK_LIMITS_DEG
from katanad.drivers.tracker import PoseSample
from katanad.errors import InputError
from katanad.kinematics.forward import euler_zxz
from katanad.kinematics.model import N_JOINTS

#: The JSON Schema (``protocols/schemas/<name>.json``) this record conforms to.
SCHEMA = "katanad.CampaignPose"

#: How far past a joint limit a recorded encoder reading may lie (deg).
READING_TOLERANCE_DEG = 1.0

#: Which set a pose belongs to: calibration, held-out validation, or verification.
SPLITS = ("calib", "valid", "verify")

Numbers = tuple[float, ...]


@dataclass(frozen=True)
class PoseRecord:
    """One completed measurement pose: the joints as the encoders read them (model degrees and
    raw counts), and the tool in the nominal base frame, averaged over ``samples`` frames with
    per-axis spread ``std_mm``. ``orientation_deg`` (ZXZ Euler) is None for a tracker that gives
    positions only."""

    pose_index: int
    q_deg: Numbers
    encoder: tuple[int, ...]
    position_mm: Numbers
    orientation_deg: Numbers | None
    samples: int
    std_mm: Numbers
    pose_id: str | None = None
    split: str | None = None
    q_commanded_deg: Numbers | None = None
    #: per joint the direction of its last travel to this pose (+1, -1; 0 unknown)
    approach: tuple[int, ...] | None = None

    @classmethod
    def measured(
        cls,
        index: int,
        state: JointState,
        sample: PoseSample,
        split: str,
        approach: tuple[int, ...] | None = None,
    ) -> PoseRecord:
        """The record of pose ``index``: the joints where they settled, the tool as sampled,
        and which way each joint travelled to get there."""
        return cls(
            pose_index=index,
            pose_id=f"p{index:03d}",
            q_deg=tuple(state.q_deg.tolist()),
            encoder=tuple(int(c) for c in state.counts),
            position_mm=tuple(sample.position.tolist()),
            orientation_deg=tuple(euler_zxz(sample.rotation[None])[0].tolist()),
            samples=int(sample.count),
            std_mm=tuple(sample.std.tolist()),
            split=split,
            approach=approach,
        )

    @property
    def name(self) -> str:
        """The pose's id, or its index for a record that carries none."""
        return self.pose_id if self.pose_id is not None else str(self.pose_index)

    def to_json(self) -> dict[str, Any]:
        """The ``/campaign/poses`` message (optional fields only when set)."""
        doc: dict[str, Any] = {"pose_index": self.pose_index}
        if self.pose_id is not None:
            doc["pose_id"] = self.pose_id
        doc["q_deg"] = list(self.q_deg)
        if self.q_commanded_deg is not None:
            doc["q_commanded_deg"] = list(self.q_commanded_deg)
        doc.update(
            encoder=list(self.encoder),
            position_mm=list(self.position_mm),
            orientation_deg=None if self.orientation_deg is None else list(self.orientation_deg),
            samples=self.samples,
            std_mm=list(self.std_mm),
        )
        if self.split is not None:
            doc["split"] = self.split
        if self.approach is not None:
            doc["approach"] = list(self.approach)
        return doc

    @classmethod
    def from_json(cls, doc: object, where: str = SCHEMA) -> PoseRecord:
        """The record of a ``/campaign/poses`` message; InputError naming the field (prefixed by
        ``where``) if the message does not conform to the schema."""
        if not isinstance(doc, Mapping):
            raise InputError(f"{where}: expected a JSON object, got {_shown(doc)}")
        fields = _Fields(doc, where)
        return cls(
            pose_index=fields.integer("pose_index", minimum=0),
            q_deg=fields.joint_angles("q_deg"),
            encoder=fields.integers("encoder", 5),
            position_mm=fields.numbers("position_mm", 3),
            orientation_deg=fields.nullable_numbers("orientation_deg", 3),
            samples=fields.integer("samples", minimum=0),
            std_mm=fields.numbers("std_mm", 3),
            pose_id=fields.text("pose_id"),
            split=fields.choice("split", SPLITS),
            q_commanded_deg=fields.optional_numbers("q_commanded_deg", 5),
            approach=fields.directions("approach"),
        )


def _shown(value: object) -> str:
    return json.dumps(value)[:60] if value is not None else "nothing"


class _Fields:
    """Reads the fields of one message, each checked as ``katanad.CampaignPose`` says."""

    def __init__(self, doc: Mapping[Any, Any], where: str) -> None:
        self.doc, self.where = doc, where

    def _fail(self, name: str, expected: str) -> InputError:
        return InputError(
            f"{self.where}: {name}: expected {expected}, got {_shown(self.doc[name])}"
        )

    def _missing(self, name: str) -> InputError:
        return InputError(f"{self.where}: {name}: missing")

    def integer(self, name: str, minimum: int) -> int:
        if name not in self.doc:
            raise self._missing(name)
        value = self.doc[name]
        if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
            raise self._fail(name, f"an integer >= {minimum}")
        return value

    def _array(self, name: str, count: int, absent: bool, null: bool) -> list[Any] | None:
        """The array ``name`` (None where ``absent`` or ``null`` allows none)."""
        if name not in self.doc:
            if absent:
                return None
            raise self._missing(name)
        value = self.doc[name]
        if value is None and null:
            return None
        if not isinstance(value, list) or len(value) != count:
            raise self._fail(name, f"{count} numbers" + (" or null" if null else ""))
        return value

    def _floats(self, name: str, values: list[Any] | None) -> Numbers | None:
        if values is None:
            return None
        if not all(_is_number(v) for v in values):
            raise self._fail(name, f"{len(values)} finite numbers")
        return tuple(float(v) for v in values)

    def numbers(self, name: str, count: int) -> Numbers:
        values = self._floats(name, self._array(name, count, absent=False, null=False))
        assert values is not None  # neither absent nor null: _array has raised
        return values

    def joint_angles(self, name: str) -> Numbers:
        """Five joint angles the encoders can have read: inside a stock arm's joint ranges (a
        recording does not say which arm's), give or take ``READING_TOLERANCE_DEG`` (a settled
        servo may sit a count or two past a limit)."""
        q = self.numbers(name, N_JOINTS)
        for j, (angle, (lo, hi)) in enumerate(zip(q, STOCK_LIMITS_DEG, strict=True), start=1):
            if not lo - READING_TOLERANCE_DEG <= angle <= hi + READING_TOLERANCE_DEG:
                raise InputError(
                    f"{self.where}: {name}: joint {j} at {angle:g} deg is outside its limits "
                    f"[{lo:g}, {hi:g}]"
                )
        return q

    def nullable_numbers(self, name: str, count: int) -> Numbers | None:
        return self._floats(name, self._array(name, count, absent=False, null=True))

    def optional_numbers(self, name: str, count: int) -> Numbers | None:
        return self._floats(name, self._array(name, count, absent=True, null=False))

    def integers(self, name: str, count: int) -> tuple[int, ...]:
        values = self._array(name, count, absent=False, null=False)
        assert values is not None  # neither absent nor null: _array has raised
        if not all(isinstance(v, int) and not isinstance(v, bool) for v in values):
            raise self._fail(name, f"{count} integers")
        return tuple(values)

    def directions(self, name: str) -> tuple[int, ...] | None:
        """An optional array of one travel direction per joint: -1, 0 or +1."""
        values = self._array(name, N_JOINTS, absent=True, null=False)
        if values is None:
            return None
        if not all(v in (-1, 0, 1) and not isinstance(v, bool) for v in values):
            raise self._fail(name, f"{N_JOINTS} directions (-1, 0 or 1)")
        return tuple(int(v) for v in values)

    def text(self, name: str) -> str | None:
        value = self.doc.get(name)
        if value is not None and not isinstance(value, str):
            raise self._fail(name, "a string")
        return value

    def choice(self, name: str, allowed: tuple[str, ...]) -> str | None:
        value = self.doc.get(name)
        if value is not None and value not in allowed:
            raise self._fail(name, "one of " + ", ".join(allowed))
        return value


def _is_number(value: object) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
