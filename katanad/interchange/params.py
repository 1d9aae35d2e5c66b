"""Parameter-set YAML files: what ``calibrate --out`` writes and ``config/`` and write-back load.

    format: katanad-parameters/1
    source: {method: lm, ...}          # free-form provenance, optional
    parameters: {alpha0: 0.0, a0: 0.0, ..., d6: 200.0}   # degrees and mm, all 23

A file written for the arm must name all 23 parameters, so a missing line never silently means
nominal; ``complete=False`` accepts a partial set over nominal (emulator truth files). What goes
into an arm passes ``check_writable`` first.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import yaml

from katanad.drivers.katana.encoding import REAL32_MAX
from katanad.errors import InputError
from katanad.interchange.yaml_input import read_yaml
from katanad.kinematics.model import (
    IS_ANGLE,
    NOMINAL,
    PARAMETER_NAMES,
    PLAUSIBLE_ANGLE_DEG,
    PLAUSIBLE_DEVIATION,
    PLAUSIBLE_LENGTH_MM,
    FloatArray,
    outside_band,
    parameters_to_mapping,
)

FORMAT = "katanad-parameters/1"


def parameters_document(params: FloatArray, source: dict[str, Any] | None = None) -> dict[str, Any]:
    doc: dict[str, Any] = {"format": FORMAT}
    if source:
        doc["source"] = source
    doc["parameters"] = {k: round(v, 9) for k, v in parameters_to_mapping(params).items()}
    return doc


def write_parameters(path: Path, params: FloatArray, source: dict[str, Any] | None = None) -> None:
    text = yaml.safe_dump(parameters_document(params, source), sort_keys=False)
    try:
        path.write_text(
            "# Katana 450 kinematic parameters (degrees, mm), katanad\n" + text, encoding="utf-8"
        )
    except OSError as exc:
        raise InputError(f"{path}: cannot write: {exc.strerror or exc}") from None


def parse_parameters(doc: object, where: str, complete: bool = True) -> FloatArray:
    """The parameter vector of a loaded document; ``where`` names it in errors."""
    if not isinstance(doc, dict) or not isinstance(doc.get("parameters"), dict):
        raise InputError(f"{where}: expected a mapping with a 'parameters' mapping of the 23 names")
    values = doc["parameters"]
    unknown = sorted(str(k) for k in values if k not in PARAMETER_NAMES)
    if unknown:
        raise InputError(f"{where}: parameters: unknown name(s) {', '.join(unknown)}")
    missing = [n for n in PARAMETER_NAMES if n not in values]
    if complete and missing:
        raise InputError(f"{where}: parameters: missing {', '.join(missing)} (all 23 are required)")
    out = np.array(NOMINAL)
    for i, name in enumerate(PARAMETER_NAMES):
        if name in values:
            value = values[name]
            if (
                isinstance(value, bool)
                or not isinstance(value, int | float)
                or not np.isfinite(value)
            ):
                raise InputError(f"{where}: parameters.{name}: expected a number, got {value!r}")
            out[i] = float(value)
    return out


def read_parameters(path: Path, complete: bool = True) -> FloatArray:
    return parse_parameters(read_yaml(path), str(path), complete)


def check_writable(params: FloatArray, where: str) -> None:
    """Refuse, naming every offending parameter, a set that must never reach an arm: a value
    the nodes' REAL32 cannot hold, or one outside the plausibility band around the nominal
    geometry (``katanad.kinematics.model.PLAUSIBLE_DEVIATION``). ``params write``/``restore``
    and the campaign's write-back all check here, before anything is written.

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
    if problems:
        raise InputError(
            f"{where}: refused, nothing written: {'; '.join(problems)} (plausibility band: "
            f"nominal +- {PLAUSIBLE_LENGTH_MM:g} mm, +- {PLAUSIBLE_ANGLE_DEG:g} deg)"
        )
