"""The campaign's report: ``report.md`` (the paper's tables plus identifiability and
verification), ``result.json`` (the calibrate JSON plus campaign facts) and plots."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from katanad.arm.interface import Arm
from katanad.arm.kni_store import CONFIGURATION_PARAMETERS, configuration_only
from katanad.arm.ros_joints import arm_urdf, kni_configuration_of
from katanad.calibration.identify import CalibrationResult, pose_errors
from katanad.calibration.influence import influence
from katanad.calibration.problem import Measurements, extend, residuals
from katanad.campaign.iso_test import iso9283_file, iso9283_plot
from katanad.campaign.model_before import MIXED_MODEL
from katanad.kinematics.model import (
    EFFECT_NAMES,
    ArmModel,
    FloatArray,
    effects_to_mapping,
    parameters_to_mapping,
)
from katanad.plan import Plan
from katanad.plots import BLUE, RED, plot_influence, plot_pose_errors
from katanad.svg import Style
from katanad.tables import calibration_report

if TYPE_CHECKING:
    from katanad.campaign.outcome import Outcome

#: The campaign's URDF, beside result.json.
URDF_FILE = "katana.urdf"


def _check_text(directory: Path, plan: Plan) -> str:
    """What the campaign's arm check said, or why there was none."""
    if not (directory / "check.json").exists():
        if not plan.check.enabled:
            return "Arm check: off (check.enabled: false)."
        return "Arm check: skipped (run-campaign --skip-check): the arm was not checked first."
    passed = json.loads((directory / "check.json").read_text(encoding="utf-8")).get("passed")
    return f"Arm check: {'passed' if passed else 'FAILED'} before the poses (check.md)."


def write_report(
    directory: Path,
    plan: Plan,
    outcome: Outcome,
    data: Measurements,
    split: tuple[str, ...],
    before: ArmModel,
    arm: Arm,
    events: list[dict[str, Any]],
    write_back_message: str | None = None,
) -> None:
    """The report of a calibrated campaign (``outcome.result``), its ``events`` so far.
    ``write_back_message`` is given when the campaign was cut short after calibrating: what the
    write-back had said by then, ``outcome.status`` and ``message`` saying how it ended. The
    plots are drawn either way: SVG, in milliseconds, well inside the 2 s a stop is answered in."""
    result = outcome.result
    assert result is not None
    said = outcome.message if write_back_message is None else write_back_message
    doc = result.to_json()
    doc["campaign"] = {
        "id": outcome.campaign_id,
        "robot": plan.robot,
        "poses_planned": outcome.poses_planned,
        "poses_measured": outcome.poses_measured,
        "skipped": outcome.skipped,
        "write_back": plan.write_back.mode,
        "written": outcome.written,
        "write_failure": (
            None if outcome.write_failure is None else outcome.write_failure.to_json()
        ),
        "rejected": outcome.rejected,
        "put_back": outcome.put_back,
        "write_back_message": said,
        "parameters_before": parameters_to_mapping(before.params),
        "joint_effects_before": effects_to_mapping(before.effects),
    }
    if write_back_message is not None:
        doc["campaign"]["ended"] = {"status": outcome.status, "message": outcome.message}
    if outcome.verification is not None:
        doc["verification"] = outcome.verification.to_json()
    if outcome.iso9283:
        doc["iso9283"] = outcome.iso9283
    configuration = _kni_configuration(plan, data, split, result)
    if configuration is not None:
        doc["kni_configuration"] = configuration
    (directory / "result.json").write_text(json.dumps(doc, indent=1), encoding="utf-8")

    lines = [
        f"# Calibration campaign {outcome.campaign_id}",
        "",
        f"Robot `{plan.robot}`, {outcome.poses_measured} of {outcome.poses_planned} poses measured"
        + (f", skipped: {outcome.skipped}" if outcome.skipped else "")
        + f". Write-back: {plan.write_back.mode}, {_write_back_text(outcome, said)}.",
        *([] if write_back_message is None else ["", _cut_short_text(outcome)]),
        *_mixed_model_lines(events),
        "",
        f"Model: {plan.calibration.model}; {_approach_text(plan)}.",
        "",
        _check_text(directory, plan),
        "",
        "```",
        calibration_report([result]),
        "```",
        *_joint_effect_lines(result, outcome.written),
    ]
    if outcome.verification is not None:
        lines += [
            "",
            "## Verification (fresh Cartesian targets through IK)",
            "",
            "| model | targets | mean mm | max mm |",
            "|---|---:|---:|---:|",
        ]
        for name, row in outcome.verification.to_json().items():
            lines.append(
                f"| {name} | {row['targets']} | {row['mean_mm']:.4f} | {row['max_mm']:.4f} |"
            )
    lines += iso9283_lines(outcome.iso9283)
    if configuration is not None:
        lines += [
            "",
            "## What KNI's own kinematics gets",
            "",
            "The controller's configuration holds the joint zeros and segment lengths only "
            f"({', '.join(CONFIGURATION_PARAMETERS)}); katanad's model file holds all 23. "
            "Held-out mean |dP| of each:",
            "",
            "| model | held-out mean mm |",
            "|---|---:|",
            f"| full model (katanad's IK, verification) | {configuration['full_dp_mm']:.4f} |",
            f"| configuration only (KNI's kinematics) | {configuration['held_out_dp_mm']:.4f} |",
        ]
    urdf_config = kni_configuration_of(arm)
    (directory / URDF_FILE).write_text(
        arm_urdf(result.parameters, f"campaign {outcome.campaign_id}", urdf_config),
        encoding="utf-8",
    )
    lines += [
        "",
        "## For ROS and other URDF tools",
        "",
        f"`{URDF_FILE}` is this calibration as a URDF, a drop-in for katana_description's "
        "Katana 450 chain (joints `katana_motor1_pan_joint` .. `katana_motor5_wrist_roll_joint`, "
        "`katana_calibration_target` at the measured tool point), with joint values as the ROS "
        "`katana_driver` publishes them"
        + (f" for `{urdf_config}`" if urdf_config else "")
        + ". Load it as `robot_description` (a launch file's "
        f'`<param name="robot_description" textfile="/path/to/{URDF_FILE}"/>`). It is '
        "kinematic (no meshes) and holds the geometric model only"
        + (
            ": a URDF has no place for the joint compliance and backlash, so a ROS user's "
            "kinematics is the geometric part of this calibration."
            if result.effects.any()
            else "."
        ),
        "",
        "Plots: [`influence.svg`](influence.svg), [`errors.svg`](errors.svg).",
    ]
    (directory / "report.md").write_text("\n".join(lines) + "\n", encoding="utf-8")
    _plots(directory, data, split, before, result.vector)


def _approach_text(plan: Plan) -> str:
    m = plan.motion
    if m.final_approach == "unidirectional":
        return (
            f"unidirectional final approach (every joint arrives from {m.final_approach_deg:g} "
            "deg below each pose, so its play is taken up on the same side everywhere)"
        )
    return "free final approach (each joint arrives from wherever it was; its play differs)"


def _cut_short_text(outcome: Outcome) -> str:
    """How a campaign cut short after calibrating ended, and how to go on from there."""
    return (
        f"**Ended {outcome.status} after calibrating**: {outcome.message}. This report holds what "
        "was done by then; `katanad run-campaign plan.yaml --resume .` run in this directory goes "
        "on from there (nothing is measured again)."
    )


def _mixed_model_lines(events: list[dict[str, Any]]) -> list[str]:
    """Each time a run of the campaign found the arm holding a mixed parameter set."""
    return [
        line
        for e in events
        if e.get("kind") == MIXED_MODEL
        for line in ("", f"**The arm held a mixed parameter set** as a run began: {e['message']}.")
    ]


def _write_back_text(outcome: Outcome, said: str) -> str:
    """The write-back's outcome, ``said`` what it said of it."""
    restore = "`katanad params restore params-before.yaml --plan plan.yaml`"
    if outcome.rejected is not None:
        if outcome.put_back:
            return (
                f"written, then **REJECTED**: {said}. The arm holds the model it held "
                "before the campaign again"
            )
        return (
            f"written, **REJECTED**, and **NOT put back**: {said}. To put back the "
            f"model the arm held before the campaign, run in this directory: {restore}"
        )
    if outcome.written:
        return "written"
    failure = outcome.write_failure
    if failure is None:
        return f"not written ({said})" if said else "not written"
    text = f"**FAILED**: {said}"
    if not failure.unchanged:
        text += (
            ". The set the arm held before the campaign is in `params-before.yaml`; to put it "
            f"back, run in this directory: {restore}"
        )
    return text + (
        ". Once the cause is fixed, `katanad run-campaign plan.yaml --resume .` run in this "
        "directory retries the write-back (nothing is measured again)"
    )


_ISO_COLUMNS = (
    ("AP_mm", "AP_P mm"),
    ("AP_a_deg", "AP_a deg"),
    ("AP_b_deg", "AP_b deg"),
    ("AP_c_deg", "AP_c deg"),
    ("RP_mm", "RP_l mm"),
    ("RP_a_deg", "RP_a ±deg"),
    ("RP_b_deg", "RP_b ±deg"),
    ("RP_c_deg", "RP_c ±deg"),
)


def iso9283_lines(tests: dict[str, dict[str, Any]]) -> list[str]:
    """The report's ISO 9283 section: each test's table in the standard's layout, and with an
    old and a new model, AP and RP side by side."""
    if not tests:
        return []
    first = next(iter(tests.values()))
    lines = [
        "",
        "## ISO 9283 pose accuracy (AP) and repeatability (RP)",
        "",
        f"{first['cycles']} cycles through P1..P5 on plane {first['plane']} of the test cube, "
        f"wrist pitch {first['orientation']['pitch_deg']:g} deg, roll "
        f"{first['orientation']['roll_deg']:g} deg; every pose approached from the one before it "
        "(`/iso9283/attained`; orientation a, b, c about the base's x, y, z).",
    ]
    for model, test in tests.items():
        lines += [
            "",
            f"**{model} model** (`{iso9283_file(model)}`):",
            "",
            "| pose | " + " | ".join(title for _, title in _ISO_COLUMNS) + " |",
            "|---|" + "---:|" * len(_ISO_COLUMNS),
        ]
        for name, row in test["poses"].items():
            values = " | ".join(f"{row[key]:.4f}" for key, _ in _ISO_COLUMNS)
            lines.append(f"| {name} | {values} |")
    if {"old", "new"} <= set(tests):
        old, new = tests["old"]["poses"], tests["new"]["poses"]
        lines += [
            "",
            "Calibration changes pose accuracy; repeatability is the servo's and the tracker's:",
            "",
            "| pose | AP old mm | AP new mm | RP old mm | RP new mm |",
            "|---|---:|---:|---:|---:|",
        ]
        for name in old:
            lines.append(
                f"| {name} | {old[name]['AP_mm']:.4f} | {new[name]['AP_mm']:.4f} | "
                f"{old[name]['RP_mm']:.4f} | {new[name]['RP_mm']:.4f} |"
            )
    return lines


def write_iso_report(directory: Path, plan: Plan, outcome: Outcome) -> None:
    """``katanad iso9283``'s report.md: the test with the arm's stored model."""
    lines = [
        f"# ISO 9283 test {outcome.campaign_id}",
        "",
        f"Robot `{plan.robot}`, the arm's stored model commanded through katanad's IK"
        + (
            " and its joint effects (compliance under the plan's loads, and play)."
            if _iso_compensated(outcome)
            else "."
        ),
        *iso9283_lines(outcome.iso9283),
        "",
        "Plot: " + ", ".join(f"`{iso9283_plot(m)}`" for m in outcome.iso9283) + ".",
    ]
    (directory / "report.md").write_text("\n".join(lines) + "\n", encoding="utf-8")


def _iso_compensated(outcome: Outcome) -> bool:
    return any(doc.get("joint_effects_compensated") for doc in outcome.iso9283.values())


def _joint_effect_lines(result: CalibrationResult, written: bool) -> list[str]:
    """The identified compliances and backlashes with their standard errors, if any."""
    identified = [n for n in result.identifiability.identified if n in EFFECT_NAMES]
    if not identified:
        return []
    lines = [
        "",
        "## Beyond geometry: joint compliance and backlash",
        "",
        "| joint effect | value | standard error |",
        "|---|---:|---:|",
    ]
    for name in identified:
        unit = "deg/(N·m)" if name.startswith("compliance") else "deg"
        error = result.std_errors.get(name, float("nan"))
        lines.append(f"| {name} | {result.joint_effects[name]:.5f} {unit} | {error:.5f} |")
    held = [n for n in result.identifiability.fixed if n in EFFECT_NAMES]
    if held:
        kept = ", ".join(f"{n} = {result.joint_effects[n]:g}" for n in held)
        lines += ["", f"Not observable from these poses (kept as the arm had them): {kept}."]
    lines += [
        "",
        "Compliances act on the gravity torque of the plan's loads (`calibration.tool_mass_kg`, "
        "`tool_offset_mm`, `link_masses`); the new model's verification and ISO 9283 test "
        "command through them"
        + (
            ", and they are stored in the arm with the parameters (every later campaign's old "
            "model and `katanad iso9283` command through them too)."
            if written
            else "."
        ),
    ]
    return lines


def _kni_configuration(
    plan: Plan, data: Measurements, split: tuple[str, ...], result: CalibrationResult
) -> dict[str, object] | None:
    """For an arm driven over KNI: the held-out error of the whole calibrated model and of only
    what its configuration file holds (no joint effects either: KNI's kinematics has none).
    None for other arms, or without held-out poses."""
    if not plan.bus.speaks_kni() or result.validation is None:
        return None
    only = extend(configuration_only(result.parameters), result.base)
    validation = data.subset(np.array(split) == "valid")
    return {
        "parameters": list(CONFIGURATION_PARAMETERS),
        "held_out_dp_mm": pose_errors(validation, only)["dp"],
        "full_dp_mm": result.validation["after"]["dp"],
    }


def _plots(
    directory: Path,
    data: Measurements,
    split: tuple[str, ...],
    before: ArmModel,
    after: FloatArray,
) -> None:
    plot_influence(influence(data.q_deg, before.params), directory / "influence.svg", len(data))
    held = np.array(split) == "valid"
    x = np.arange(len(data))
    e0 = np.linalg.norm(residuals(data, extend(before.params, effects=before.effects)), axis=1)
    e1 = np.linalg.norm(residuals(data, after), axis=1)
    series = {
        "before": (x, e0),
        "after (calibration poses)": (x[~held], e1[~held]),
        "after (held out)": (x[held], e1[held]),
    }
    styles = {
        "before": Style("black", "."),
        "after (calibration poses)": Style(BLUE, "."),
        "after (held out)": Style(RED, "o"),
    }
    plot_pose_errors(directory / "errors.svg", series, "pose (measuring order)", styles)
