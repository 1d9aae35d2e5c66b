"""Parameter-set YAML files: what ``calibrate --out`` writes and ``config/`` and write-back load.

    format: katanad-parameters/2
    source: {method: lm, ...}          # free-form provenance, optional
    parameters: {alpha0: 0.0, a0: 0.0, ..., d6: 200.0}   # degrees and mm, all 23
    joint_effects:                      # optional: the joints beyond geometry, all 10
      compliance1: 0.0                  # deg per N·m of gravity torque, joints 1..5
      ...
      backlash5: 0.03                   # deg of full play, joints 1..5

A model without joint effects is written as ``katanad-parameters/1`` (the same file less the
section, as every katanad before the section wrote it), so a geometric calibration's file reads
anywhere it always did; both versions are read. A file written for the arm must name all 23
parameters (and, with the section, all 10 effects), so a missing line never silently means
nominal; ``complete=False`` accepts a partial set over nominal (emulator truth files). What goes
into an arm passes ``check_writable`` first.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from katanad.drivers.katana.encoding import REAL32_MAX
from katanad.errors import InputError
from katanad.interchange.yaml_input import read_yaml
from katanad.kinematics.model import (
    EFFECT_NAMES,
    IS_ANGLE,
    NO_EFFECTS,
    NOMINAL,
    PARAMETER_NAMES,
    PLAUSIBLE_ANGLE_DEG,
    PLAUSIBLE_BACKLASH,
    PLAUSIBLE_COMPLIANCE,
    PLAUSIBLE_DEVIATION,
    PLAUSIBLE_LENGTH_MM,
    FloatArray,
    effects_to_mapping,
    implausible_effects,
    outside_band,
    parameters_to_mapping,
)

GEOMETRIC_FORMAT = "katanad-parameters/1"
FORMAT = "katanad-parameters/2"
EFFECTS_KEY = "joint_effects"


def parameters_document(
    params: FloatArray, source: dict[str, Any] | None = None, effects: FloatArray | None = None
) -> dict[str, Any]:
    """The file's document: version 1 for a geometric model, 2 with its joint effects."""
    with_effects = effects is not None and bool(np.any(effects))
    doc: dict[str, Any] = {"format": FORMAT if with_effects else GEOMETRIC_FORMAT}
    if source:
        doc["source"] = source
    doc["parameters"] = {k: round(v, 9) for k, v in parameters_to_mapping(params).items()}
    if with_effects:
        assert effects is not None
        # Unrounded: a compliance of 1e-3 rounded to 1e-9 would no longer be the REAL32 stored.
        doc[EFFECTS_KEY] = effects_to_mapping(effects)
    return doc


def write_parameters(
    path: Path,
    params: FloatArray,
    source: dict[str, Any] | None = None,
    effects: FloatArray | None = None,
) -> None:
    text = yaml.safe_dump(parameters_document(params, source, effects), sort_keys=False)
    heading = "# Katana 450 kinematic parameters (degrees, mm)"
    if effects is not None and np.any(effects):
        heading += " and joint effects (deg per N·m, deg)"
    try:
        path.write_text(f"{heading}, katanad\n" + text, encoding="utf-8")
    except OSError as exc:
        raise InputError(f"{path}: cannot write: {exc.strerror or exc}") from None


def parse_parameters(doc: object, where: str, complete: bool = True) -> FloatArray:
    """The parameter vector of a loaded document; ``where`` names it in errors."""
    if not isinstance(doc, dict) or not isinstance(doc.get("parameters"), dict):
        raise InputError(f"{where}: expected a mapping with a 'parameters' mapping of the 23 names")
    return _numbers(doc["parameters"], PARAMETER_NAMES, NOMINAL, f"{where}: parameters", complete)


def parse_model(doc: object, where: str) -> tuple[FloatArray, FloatArray]:
    """The 23 parameters and the 10 joint effects (zero without the section) of a whole model's
    document, every name required; the format, when given, must be one this reads."""
    params = parse_parameters(doc, where)
    assert isinstance(doc, dict)
    version = doc.get("format")
    if version is not None and version not in (GEOMETRIC_FORMAT, FORMAT):
        raise InputError(
            f"{where}: format: {version!r} is not one this katanad reads "
            f"({GEOMETRIC_FORMAT}, {FORMAT})"
        )
    if version == GEOMETRIC_FORMAT and EFFECTS_KEY in doc:
        raise InputError(f"{where}: {EFFECTS_KEY} needs format {FORMAT}, the file says {version}")
    return params, parse_effects(doc, where)


def parse_effects(doc: dict[str, Any], where: str) -> FloatArray:
    """The 10 joint effects of a document's ``joint_effects`` section, all named; zero without
    the section."""
    section = doc.get(EFFECTS_KEY)
    if section is None:
        return np.array(NO_EFFECTS)
    if not isinstance(section, dict):
        raise InputError(f"{where}: {EFFECTS_KEY}: expected a mapping of the 10 joint effects")
    return _numbers(section, EFFECT_NAMES, NO_EFFECTS, f"{where}: {EFFECTS_KEY}", True)


def _numbers(
    values: dict[Any, Any],
    names: Sequence[str],
    default: FloatArray,
    where: str,
    complete: bool,
) -> FloatArray:
    """The named numbers of a mapping as a vector in ``names`` order over ``default``."""
    unknown = sorted(str(k) for k in values if k not in names)
    if unknown:
        raise InputError(f"{where}: unknown name(s) {', '.join(unknown)}")
    missing = [n for n in names if n not in values]
    if complete and missing:
        raise InputError(f"{where}: missing {', '.join(missing)} (all {len(names)} are required)")
    out = np.array(default, dtype=float)
    for i, name in enumerate(names):
        if name in values:
            value = values[name]
            if (
                isinstance(value, bool)
                or not isinstance(value, int | float)
                or not np.isfinite(value)
            ):
                raise InputError(f"{where}.{name}: expected a number, got {value!r}")
            out[i] = float(value)
    return out


def read_parameters(path: Path, complete: bool = True) -> FloatArray:
    return parse_parameters(read_yaml(path), str(path), complete)


def read_model_file(path: Path) -> tuple[FloatArray, FloatArray]:
    """The whole model a parameter file holds: its 23 parameters and 10 joint effects."""
    return parse_model(read_yaml(path), str(path))


def check_writable(params: FloatArray, where: str, effects: FloatArray | None = None) -> None:
    """Refuse, naming every offending value, a model that must never reach an arm: a value the
    nodes' REAL32 cannot hold, a parameter outside the plausibility band around the nominal
    geometry (``katanad.kinematics.model.PLAUSIBLE_DEVIATION``), or a joint effect outside its
    own (``PLAUSIBLE_COMPLIANCE``, ``PLAUSIBLE_BACKLASH``). ``params write``/``restore`` and the
    campaign's write-back all check here, before anything is written.

    Inside the band no value exceeds 210 (mm or deg), where REAL32 rounding moves it by less
    than 8e-6; a tiny value (1e-50) rounds to 0, a change below 1e-44: nothing to refuse.
    """
    implausible = set(outside_band(params))
    problems = []
    for i, (name, value) in enumerate(zip(PARAMETER_NAMES, params, strict=True)):
        unit = "deg" if IS_ANGLE[i] else "mm"
        if not abs(value) <= REAL32_MAX:
            problems.append(
                f"parameters.{name} = {value:g} does not fit the arm's REAL32 (|x| <= 3.4e38)"
            )
        elif i in implausible:
            problems.append(
                f"parameters.{name} = {value:g} {unit} is outside {NOMINAL[i]:g} +- "
                f"{PLAUSIBLE_DEVIATION[i]:g} {unit}"
            )
    band = f"nominal +- {PLAUSIBLE_LENGTH_MM:g} mm, +- {PLAUSIBLE_ANGLE_DEG:g} deg"
    if effects is not None:
        low, high = PLAUSIBLE_BACKLASH
        for i in implausible_effects(effects):
            name, value = EFFECT_NAMES[i], effects[i]
            allowed = (
                f"+- {PLAUSIBLE_COMPLIANCE:g} deg per N·m"
                if name.startswith("compliance")
                else f"{low:g} .. {high:g} deg"
            )
            problems.append(f"{EFFECTS_KEY}.{name} = {value:g} is outside {allowed}")
        band += (
            f"; joint effects: compliance +- {PLAUSIBLE_COMPLIANCE:g} deg per N·m, "
            f"backlash {low:g} .. {high:g} deg"
        )
    if problems:
        raise InputError(
            f"{where}: refused, nothing written: {'; '.join(problems)} (plausibility band: {band})"
        )
