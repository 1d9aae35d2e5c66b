"""Where a KNI arm keeps its kinematic model: the lab's KNI configuration file and katanad's own
model file beside it. The controller itself stores no geometry.

The configuration holds what KNI's own kinematics can use: each motor's ``angleOffset`` (the
joint's zero) and the segment lengths ``segment1..3`` (a2, a3, d5). The model file holds all 23
parameters, the 10 joint effects (``joint_effects``, none in a geometric model's file), the
stamp and calibration id, and the angleOffsets katanad counts joint angles from
(``base_angle_offsets_deg``: the configuration's as katanad first found them). The two together
reproduce the model exactly, with nothing counted twice:

- katanad's joint angle of a motor is ``q = sign * K + zero`` of KNI's angle ``K = base - (enc -
  encoderOffset) * 360 / (encodersPerCycle * rotationDirection)``, by the arm's joint convention
  (``katanad.arm.coding``: sign -1 on joints 4 and 5) and from the recorded ``base`` (not the
  file's current angleOffset), so the same counts are the same angle before and after a
  write-back;
- a write puts each joint's zero error into the configuration, ``angleOffset = base + sign *
  (theta - theta_nominal)``: a KNI user's angle then includes it, and katanad's model (whose
  theta holds it) does not count it again because katanad's angle does not take it from the
  file.

A write is all or nothing: both new files are written beside the old ones and synced, the
configuration is backed up (``NAME.bak``), then the two renames; if the second fails the first
is undone. Every other byte of the configuration stays as it was.

A model file an earlier katanad wrote under its old joint convention (formats 1 and 2) is
refused, naming it: its joint zeros are counted from another angle base.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from katanad.arm.coding import KNI_SIGN
from katanad.arm.interface import StoredModel
from katanad.drivers.errors import ModelWriteError
from katanad.drivers.kni.config_file import KniConfig, parse_config, rewrite_config
from katanad.errors import InputError
from katanad.interchange.params import (
    EFFECTS_KEY,
    NOT_CONVERTED,
    OLD_CONVENTION,
    parse_effects,
    parse_parameters,
)
from katanad.kinematics.model import (
    INDEX,
    N_JOINTS,
    NO_EFFECTS,
    NOMINAL,
    FloatArray,
    effects_to_mapping,
    parameters_to_mapping,
)

#: The model file's format, the joint effects included when the model has any. Versions 1
#: (geometric) and 2 (with the effects) were written under katanad's old joint convention, their
#: joint zeros counted from another angle base: they are refused, never read as this one's.
MODEL_FORMAT = "katanad-kni-model/3"
OLD_CONVENTION_MODEL_FORMATS = ("katanad-kni-model/1", "katanad-kni-model/2")
#: The model parameter each configuration segment length is (mm).
SEGMENT_PARAMETERS = {1: "a2", 2: "a3", 3: "d5"}
_THETA = np.array([INDEX[f"theta{j}"] for j in range(1, N_JOINTS + 1)])
#: Agreement between the configuration and the model file: the file's decimals (1e-9) with room.
_AGREE = 1e-7
_STORE_KEY = "model-file"


class KniStoreError(ModelWriteError):
    """The model could not be written into the configuration and the model file."""

    def __init__(self, message: str, outcome: FileWriteOutcome) -> None:
        super().__init__(f"{message}; {outcome.describe()}")
        self.outcome = outcome


@dataclass(frozen=True)
class FileWriteOutcome:
    """What a write that failed left in the two files: ``"old"``, ``"new"`` or ``"unknown"``."""

    configuration: str
    model_file: str

    @property
    def unchanged(self) -> bool:
        return self.configuration == self.model_file == "old"

    def describe(self) -> str:
        if self.unchanged:
            return "nothing was changed: the configuration and the model file hold the OLD model"
        return (
            f"the configuration holds the {self.configuration.upper()} model, "
            f"the model file the {self.model_file.upper()} one"
        )

    def to_json(self) -> dict[str, object]:
        return {"configuration": self.configuration, "model_file": self.model_file}


@dataclass(frozen=True)
class KniModel:
    """What the two files hold together."""

    config: KniConfig
    params: FloatArray  # (23,)
    effects: FloatArray  # (10,)
    base_angle_offsets_deg: FloatArray  # (5,)
    stamp: int
    calibration_id: int
    disagreement: str | None

    def stored(self) -> StoredModel:
        return StoredModel(
            self.params,
            {_STORE_KEY: self.stamp},
            {_STORE_KEY: self.calibration_id},
            self.disagreement,
            self.effects,
        )


def config_angle_offsets(params: FloatArray, base: FloatArray) -> FloatArray:
    """The configuration's angleOffset per joint that carries the model's zero errors: KNI's
    angle turns the other way from the model's on joints 4 and 5 (``katanad.arm.coding``), so
    their zero error enters it with the opposite sign."""
    offsets: FloatArray = base + KNI_SIGN * (params[_THETA] - NOMINAL[_THETA])
    return offsets


def config_segments(params: FloatArray) -> dict[int, float]:
    return {n: float(params[INDEX[name]]) for n, name in SEGMENT_PARAMETERS.items()}


#: What a KNI configuration holds of the model (KNI's own kinematics uses nothing else).
CONFIGURATION_PARAMETERS = tuple(f"theta{j}" for j in range(1, N_JOINTS + 1)) + tuple(
    SEGMENT_PARAMETERS.values()
)
#: Not the arm's geometry: the tool point a user of KNI sets for their own tool.
_TOOL_PARAMETERS = ("d6",)


def configuration_only(params: FloatArray) -> FloatArray:
    """The model a user of KNI's own kinematics gets from ``params`` written into the
    configuration: its joint zeros and segment lengths, every other link parameter nominal
    (the tool point ``d6`` kept: a KNI user sets their own tool)."""
    kept = [INDEX[name] for name in CONFIGURATION_PARAMETERS + _TOOL_PARAMETERS]
    out = np.array(NOMINAL, dtype=float)
    out[kept] = params[kept]
    return out


def default_model_path(config: Path) -> Path:
    return config.with_name(config.name + ".katanad-model.json")


class KniStore:
    """The configuration file ``config`` and the model file ``model`` (default: beside it)."""

    def __init__(self, config: Path, model: Path | None = None) -> None:
        self.config_path = config
        self.model_path = model or default_model_path(config)

    def read(self) -> KniModel:
        """Both files; the model file missing means a configuration katanad never wrote: the
        nominal model with the configuration's segment lengths, counted from its angleOffsets."""
        return self._model_of(self._read_config_bytes())

    def rewritten(self, data: bytes, params: FloatArray, base_deg: FloatArray) -> bytes:
        """The configuration ``data`` holding ``params``' joint zeros (counted from the
        angleOffsets ``base_deg``) and segment lengths, every other byte as it was."""
        offsets = config_angle_offsets(params, base_deg)
        return rewrite_config(
            data,
            {j: float(offsets[j - 1]) for j in range(1, N_JOINTS + 1)},
            config_segments(params),
            str(self.config_path),
        )

    def _model_of(self, data: bytes) -> KniModel:
        config = parse_config(data, str(self.config_path))
        file_offsets = np.array(config.angle_offsets_deg)
        if not self.model_path.exists():
            params = np.array(NOMINAL, dtype=float)
            for n, name in SEGMENT_PARAMETERS.items():
                params[INDEX[name]] = config.segments_mm[n - 1]
            return KniModel(config, params, np.array(NO_EFFECTS), file_offsets, 0, 0, None)
        doc = self._read_model_doc()
        params, effects, base = _model_values(doc, str(self.model_path))
        disagreement = self._disagreement(config, params, base)
        written = doc.get("configuration", {}).get("sha256")
        if disagreement and written is not None and written != hashlib.sha256(data).hexdigest():
            disagreement += (
                " (the model file was written for another version of it: a write cut between "
                "its two renames, or an edit since)"
            )
        stamp, calibration_id = int(doc["stamp"]), int(doc["calibration_id"])
        return KniModel(config, params, effects, base, stamp, calibration_id, disagreement)

    def _read_config_bytes(self) -> bytes:
        try:
            return self.config_path.read_bytes()
        except OSError as exc:
            raise InputError(
                f"{self.config_path}: cannot read the KNI configuration: {exc.strerror or exc}"
            ) from None

    def _read_model_doc(self) -> dict[str, Any]:
        where = str(self.model_path)
        try:
            doc = json.loads(self.model_path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise InputError(f"{where}: not a readable katanad model file: {exc}") from None
        version = doc.get("format") if isinstance(doc, dict) else None
        if version in OLD_CONVENTION_MODEL_FORMATS:
            # Without the model file the configuration reads as one katanad never wrote: a
            # nominal model counted from its angleOffsets as they stand, a campaign's start.
            raise InputError(
                f"{where}: refused: a {version} model file, {OLD_CONVENTION}; move it aside and "
                f"recalibrate the arm (without it katanad reads {self.config_path} as a "
                f"configuration it never wrote: a nominal model, counted from its angleOffsets "
                f"as they stand); {NOT_CONVERTED}"
            )
        if not isinstance(doc, dict) or version != MODEL_FORMAT:
            raise InputError(f"{where}: format: expected {MODEL_FORMAT!r}")
        for key in ("stamp", "calibration_id"):
            if not isinstance(doc.get(key), int):
                raise InputError(f"{where}: {key}: expected an integer")
        return doc

    def _disagreement(self, config: KniConfig, params: FloatArray, base: FloatArray) -> str | None:
        """Where the configuration no longer says what the model file was written with."""
        expected = config_angle_offsets(params, base)
        found = np.array(config.angle_offsets_deg)
        parts = [
            f"motor {j + 1} angleOffset {found[j]:.9g} (the model file implies {expected[j]:.9g})"
            for j in np.flatnonzero(np.abs(found - expected) > _AGREE)
        ]
        for n, value in config_segments(params).items():
            if abs(config.segments_mm[n - 1] - value) > _AGREE:
                parts.append(f"segment{n} {config.segments_mm[n - 1]:.9g} (model file {value:.9g})")
        if not parts:
            return None
        return f"{self.config_path} was changed after katanad wrote it: " + "; ".join(parts)

    def write(
        self,
        params: FloatArray,
        calibration_id: int,
        stamp: int | None = None,
        should_stop: Callable[[], bool] | None = None,
        effects: FloatArray | None = None,
    ) -> KniModel:
        """Write ``params`` into both files and the joint ``effects`` (None: zero) into the
        model file, all or nothing; returns what they hold after."""
        effects = np.array(NO_EFFECTS if effects is None else effects, dtype=float)
        old_bytes = self._read_config_bytes()  # read once: what is rewritten is what was read
        old = self._model_of(old_bytes)
        new_bytes = self.rewritten(old_bytes, params, old.base_angle_offsets_deg)
        doc = {
            "format": MODEL_FORMAT,
            "parameters": parameters_to_mapping(params),
            "base_angle_offsets_deg": old.base_angle_offsets_deg.tolist(),
            "stamp": int(time.time()) if stamp is None else int(stamp),
            "calibration_id": int(calibration_id),
            "configuration": {
                "file": self.config_path.name,
                "sha256": hashlib.sha256(new_bytes).hexdigest(),
            },
        }
        if effects.any():
            doc[EFFECTS_KEY] = effects_to_mapping(effects)
        model_bytes = (json.dumps(doc, indent=2) + "\n").encode()
        config_tmp = _temporary(self.config_path)
        model_tmp = _temporary(self.model_path)
        backup = self.config_path.with_name(self.config_path.name + ".bak")
        backup_tmp = _temporary(backup)
        try:  # the backup is replaced whole too: a cut write never leaves half a backup
            _write_synced(backup_tmp, old_bytes)
            os.replace(backup_tmp, backup)
            _write_synced(config_tmp, new_bytes)
            _write_synced(model_tmp, model_bytes)
        except OSError as exc:
            _remove(config_tmp, model_tmp, backup_tmp)
            raise KniStoreError(
                f"cannot write beside {self.config_path}: {exc}", _UNCHANGED
            ) from exc
        if should_stop is not None and should_stop():
            _remove(config_tmp, model_tmp)
            raise KniStoreError("stopped before the files were replaced", _UNCHANGED)
        self._commit(config_tmp, model_tmp, old_bytes)
        written = self.read()
        if (
            written.disagreement is not None
            or not np.array_equal(written.params, params)
            or not np.array_equal(written.effects, effects)
        ):
            raise KniStoreError(
                f"read-back differs: {written.disagreement or 'parameters'}",
                FileWriteOutcome("unknown", "unknown"),
            )
        return written

    def _commit(self, config_tmp: Path, model_tmp: Path, old_bytes: bytes) -> None:
        try:
            os.replace(config_tmp, self.config_path)
        except OSError as exc:
            _remove(config_tmp, model_tmp)
            raise KniStoreError(f"cannot replace {self.config_path}: {exc}", _UNCHANGED) from exc
        try:
            os.replace(model_tmp, self.model_path)
        except OSError as exc:
            try:  # put the old configuration back: the old model file still stands
                _write_synced(config_tmp, old_bytes)
                os.replace(config_tmp, self.config_path)
            except OSError:
                outcome = FileWriteOutcome("new", "old")
            else:
                outcome = _UNCHANGED
            _remove(config_tmp, model_tmp)
            raise KniStoreError(f"cannot replace {self.model_path}: {exc}", outcome) from exc
        try:  # both renames done: only their durability is in question now
            _sync_directory(self.model_path.parent)
            _sync_directory(self.config_path.parent)
        except OSError as exc:
            raise KniStoreError(
                f"{self.config_path.parent}: the new files are in place but not synced: {exc}",
                FileWriteOutcome("new", "new"),
            ) from exc


_UNCHANGED = FileWriteOutcome("old", "old")


def _model_values(doc: dict[str, Any], where: str) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The 23 parameters and the 10 joint effects (as a parameter file's are checked: all
    named, finite; a geometric model's file has none: zero) and the 5 base
    angleOffsets of a model file: a file edited by hand names what is wrong, and a parameter
    left out is never taken as nominal."""
    params = parse_parameters(doc, where)
    effects = parse_effects(doc, where)
    offsets = doc.get("base_angle_offsets_deg")
    if not (
        isinstance(offsets, list)
        and len(offsets) == N_JOINTS
        and all(
            isinstance(v, int | float) and not isinstance(v, bool) and np.isfinite(v)
            for v in offsets
        )
    ):
        raise InputError(f"{where}: base_angle_offsets_deg: expected {N_JOINTS} finite numbers")
    return params, effects, np.array(offsets, dtype=float)


def _temporary(path: Path) -> Path:
    return path.with_name(f".{path.name}.{os.getpid()}.tmp")


def _write_synced(path: Path, data: bytes) -> None:
    with path.open("wb") as handle:
        handle.write(data)
        handle.flush()
        os.fsync(handle.fileno())


def _sync_directory(directory: Path) -> None:
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _remove(*paths: Path) -> None:
    for path in paths:
        with contextlib.suppress(OSError):
            path.unlink()
