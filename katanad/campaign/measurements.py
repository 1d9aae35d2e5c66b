"""A campaign's recorded poses as the calibration's measurements.

Here rather than in ``katanad.recording``: the recording knows its records, not what the
calibration makes of them.
"""

from __future__ import annotations

import numpy as np

from katanad.calibration.identify import CalibrationResult, Options, identify
from katanad.calibration.problem import (
    JointEffects,
    Measurements,
)
from katanad.campaign.poses import candidate_names
from katanad.errors import InputError
from katanad.kinematics.gravity import (
    KATANA_450_LINKS,
    Loads,
    gravity_direction,
    gravity_torques,
    tool_load,
)
from katanad.kinematics.model import (
    BACKLASH_NAMES,
    COMPLIANCE_NAMES,
    N_JOINTS,
    NOMINAL,
    ArmModel,
)
from katanad.plan import Plan
from katanad.recording.pose_record import PoseRecord
from katanad.recording.reader import Recording

#: The horizontal share of gravity (sin of the tilt: about 3 deg) from which joint 1 feels
#: enough of it for its compliance to be worth identifying.
TILT_FOR_JOINT_1 = 0.05


def plan_loads(plan: Plan) -> Loads:
    """What gravity pulls on, and which way, as the plan says: the tool mass and the arm's own
    links, gravity along ``calibration.gravity``."""
    c = plan.calibration
    links = KATANA_450_LINKS if c.link_masses == "katana_description" else ()
    gravity = gravity_direction(c.gravity, "calibration.gravity")
    return Loads((*links, tool_load(c.tool_mass_kg, c.tool_offset_mm)), gravity)


def joint_effect_names(plan: Plan) -> tuple[str, ...]:
    """The joint effects the plan's model identifies. Joint 1 turns about the base's z: with
    gravity along it, gravity puts no torque on joint 1, so its compliance is a candidate only
    on a tilted mounting."""
    model = plan.calibration.model
    tilted = bool(np.hypot(*plan.calibration.gravity[:2]) > TILT_FOR_JOINT_1)
    compliance = COMPLIANCE_NAMES[int(not tilted) :] if model.startswith("compliance") else ()
    return compliance + (BACKLASH_NAMES if model.endswith("backlash") else ())


def measurements_from_recording(
    recording: Recording, plan: Plan | None = None
) -> tuple[Measurements, tuple[str, ...]]:
    """The recorded calibration and validation poses as measurements, with each pose's split
    label (a record without one is a calibration pose); with a plan, each pose's gravity torques
    (``plan_loads``, at the recorded angles on the nominal geometry: the difference the errors
    make is second order) and approach directions (0 where a record has none)."""
    records = [r for r in recording.pose_records() if (r.split or "calib") in ("calib", "valid")]
    if not records:
        where = ", ".join(str(p) for p in recording.paths)
        raise InputError(f"{where}: the recording holds no completed pose")
    orientations = [r.orientation_deg for r in records]
    measurements = Measurements(
        np.array([r.q_deg for r in records]),
        np.array([r.position_mm for r in records]),
        None if any(o is None for o in orientations) else np.array(orientations),
        tuple(r.name for r in records),
        None if plan is None else _effects(records, plan),
    )
    return measurements, tuple(r.split or "calib" for r in records)


def calibrate(
    plan: Plan, data: Measurements, labels: tuple[str, ...], start: ArmModel
) -> CalibrationResult:
    """The plan's identification from the calibration poses, checked on the held-out ones."""
    label = np.array(labels)
    calibration, validation = data.subset(label == "calib"), data.subset(label == "valid")
    c = plan.calibration
    options = Options(
        c.method,
        tuple(candidate_names(plan)),
        c.identify_base,
        reject_outliers=c.reject_outliers,
        joint_effects=joint_effect_names(plan),
    )
    held_out = validation if len(validation) else None
    return identify(calibration, held_out, options, start.params, start.effects)


def _effects(records: list[PoseRecord], plan: Plan) -> JointEffects:
    q = np.array([r.q_deg for r in records])
    approach = np.array([r.approach or (0,) * N_JOINTS for r in records], dtype=float)
    return JointEffects(gravity_torques(q, NOMINAL, plan_loads(plan)), approach)
