"""Parameter-set YAML files: what ``calibrate --out`` writes and ``config/`` and write-back load.

    format: katanad-parameters/3
    source: {method: lm, ...}          # free-form provenance, optional
    parameters: {alpha0: 0.0, a0: 0.0, ..., d6: 200.0}   # degrees and mm, all 23
    joint_effects:                      # optional: the joints beyond geometry, all 10
      compliance1: 0.0                  # deg per N·m of gravity torque, joints 1..5
      ...
      backlash5: 0.03                   # deg of full play, joints 1..5

Every model is written as version 3, the section only when it has joint effects (a file
without one is a geometric model). Version 3 is the first whose joint angles are the arm's own
(Neuronics' modified-DH angles, ``katanad.arm.coding``): versions 1 (geometric) and 2 (with the
section) were written while katanad counted them as KNI's angle plus a per-joint shift, so their
joint zeros theta1..theta5 are counted from another angle base, and they are refused, never read
as if they were this one's. A file with no ``format`` (written by hand) is read as this version.
A file written for the arm must name all 23 parameters (and, with the section, all 10 effects),
so a missing line never silently means nominal; ``complete=False`` accepts a partial set over
nominal (emulator truth files). What goes into an arm passes ``check_writable`` first.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from katanad.drivers.katana.encoding import REAL32_MAX
from katanad.errors import InputError, clip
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

FORMAT = "katanad-parameters/3"
#: The versions katanad wrote before the arm's own joint convention (1 geometric, 2 with the
#: joint effects): their joint zeros are counted from KNI's angle plus a per-joint shift.
OLD_CONVENTION_FORMATS = ("katanad-parameters/1", "katanad-parameters/2")
EFFECTS_KEY = "joint_effects"
#: Why a model stored under katanad's old joint convention is refused, wherever it is stored.
OLD_CONVENTION = (
    "written under katanad's old joint convention, before it took the arm's own (Neuronics' "
    "modified-DH angles): its joint zeros theta1..theta5 are counted from another angle base, "
    "and read as this katanad's they would put every joint off"
)
#: And why it is not converted instead.
NOT_CONVERTED = (
    "a model the old katanad stored for this arm cannot be converted exactly to the arm's "
    "convention, so this katanad does not convert it"
)


def parameters_document(
    params: FloatArray, source: dict[str, Any] | None = None, effects: FloatArray | None = None
) -> dict[str, Any]:
    """The file's document, with the joint effects' section if the model has any."""
    with_effects = effects is not None and bool(np.any(effects))
    doc: dict[str, Any] = {"format": FORMAT}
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
    document, every name required; the format, when given, must be this one."""
    params = parse_parameters(doc, where)
    assert isinstance(doc, dict)
    check_format(doc, where)
    return params, parse_effects(doc, where)


def check_format(doc: dict[Any, Any], where: str) -> None:
    """Refuse a document whose ``format`` is not this version (none given: written by hand, read
    as this one), naming it; one from before the arm's joint convention says why."""
    version = doc.get("format")
    if version in OLD_CONVENTION_FORMATS:
        raise InputError(
            f"{where}: refused: a {version} file, {OLD_CONVENTION}; recalibrate the arm "
            f"(a campaign writes {FORMAT}); {NOT_CONVERTED}"
        )
    if version is not None and version != FORMAT:
        raise InputError(
            f"{where}: format: {clip(repr(version))} is not one this katanad reads ({FORMAT})"
        )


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
    doc = read_yaml(path)
    params = parse_parameters(doc, str(path), complete)
    assert isinstance(doc, dict)  # parse_parameters refuses anything else
    check_format(doc, str(path))
    return params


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
