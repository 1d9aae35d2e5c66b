"""Reproduce the paper's experiment in simulation, end to end, with no hardware.

A "true" Katana 450 whose parameters deviate from nominal by the paper's Table 2 is measured at
118 poses in the largest ISO 9283 cube of its workspace (tracker noise 0.01 mm per axis, encoders
quantised), and at a second, independent set of 118 poses in the same cube held out for
validation. All three identification methods run on the same data; the output is the paper's
Table 2/3 (identified parameters) and Table 4 (mean errors before and after) layout, on the
held-out poses and on the calibration poses themselves (which is what the paper's Table 4
averages), next to the oracle: the true parameters evaluated on the same held-out data.

Beyond the paper (issue 18): the same arm with the gear play and gravity deflection of the
emulator's truth file switched on, measured in a sequenced order (every joint's approach
direction known), calibrated with the geometric model and with compliance+backlash.

    python tools/reproduce_paper.py [--seed N] [--passes N] [--plots DIR]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np

from katanad.arm.coding import STOCK_LIMITS_DEG, counts_to_model, model_to_counts_exact
from katanad.calibration.identify import METHODS, CalibrationResult, Options, identify, pose_errors
from katanad.calibration.influence import influence
from katanad.calibration.methods import PaperOptions
from katanad.calibration.problem import (
    JointEffects,
    Measurements,
    extend,
    residuals,
)
from katanad.emulation.physics import TruthPhysics
from katanad.emulation.truth import load_truth
from katanad.kinematics.forward import forward_kinematics
from katanad.kinematics.gravity import gravity_torques
from katanad.kinematics.model import (
    BACKLASH_NAMES,
    COMPLIANCE_NAMES,
    PAPER_PARAMETERS,
    PAPER_TABLE2,
    PARAMETER_NAMES,
    parameters_from_mapping,
)
from katanad.plots import plot_influence, plot_pose_errors
from katanad.poses.iso9283 import WorkspaceLimits, cube_poses, largest_cube
from katanad.poses.sequence import Motion, sequence_poses
from katanad.simulation import simulate_measurements
from katanad.tables import calibration_report, error_table

#: Where a stock Katana 450 reaches (its joint ranges, the plan defaults).
STOCK_WORKSPACE = WorkspaceLimits.of(STOCK_LIMITS_DEG)


ROOT = Path(__file__).resolve().parents[1]

#: The paper's Table 4 (measured on the real arm, mean over 118 positions).
PAPER_TABLE4 = {
    "before": {"dx": 0.63, "dy": 0.44, "dz": 0.85, "dp": 1.21},
    "standard": {"dx": 0.28, "dy": 0.13, "dz": 0.25, "dp": 0.38},
    "influence": {"dx": 0.18, "dy": 0.10, "dz": 0.16, "dp": 0.21},
}


def run(seed: int, passes: int) -> tuple[list[CalibrationResult], Measurements, Measurements]:
    truth = parameters_from_mapping(PAPER_TABLE2)
    rng = np.random.default_rng(seed)
    calibration, _ = simulate_measurements(
        cube_poses(STOCK_WORKSPACE, 118, seed=seed).q_deg, truth, rng
    )
    validation, _ = simulate_measurements(
        cube_poses(STOCK_WORKSPACE, 118, seed=seed + 1).q_deg, truth, rng
    )
    paper = PaperOptions(passes=passes)
    results = [identify(calibration, validation, Options(m, paper=paper)) for m in METHODS]
    oracle = pose_errors(validation, extend(truth))
    print(f"oracle (true parameters) on the held-out poses: mean |dP| {oracle['dp']:.4f} mm")
    return results, calibration, validation


def beyond_geometry(seed: int) -> dict[str, float]:
    """Held-out mean |dP| (mm) of the geometric and the compliance+backlash model on the Table 2
    arm with backlash and deflection on (the truth file's values), poses in measuring order."""
    truth = dataclasses.replace(
        load_truth(ROOT / "config" / "emulator" / "paper-table2.yaml"),
        backlash=True,
        deflection=True,
    )
    physics = TruthPhysics(truth)
    rng = np.random.default_rng(seed)
    sets = []
    for offset in (0, 1):
        planned = cube_poses(STOCK_WORKSPACE, 118, seed=seed + offset).q_deg
        q = planned[sequence_poses(planned, Motion(np.full(5, 30.0), np.full(5, 60.0))).order]
        approach = np.sign(np.diff(np.vstack([q[-1:], q]), axis=0))
        counts = model_to_counts_exact(q) + rng.uniform(-2.0, 2.0, q.shape)  # servo settling
        motor = counts_to_model(np.rint(counts))  # what the encoders read
        actual = np.array(
            [physics.joint_angles(c, d) for c, d in zip(counts, approach, strict=True)]
        )
        measured = forward_kinematics(actual, truth.params).position
        measured = measured + rng.normal(0.0, 0.01, measured.shape)
        torque = gravity_torques(motor, parameters_from_mapping({}), truth.gravity_loads)
        sets.append(Measurements(motor, measured, effects=JointEffects(torque, approach)))
    calibration, validation = sets
    effects = {"geometric": (), "compliance+backlash": COMPLIANCE_NAMES[1:] + BACKLASH_NAMES}
    held_out = {}
    for name, names in effects.items():
        report = identify(calibration, validation, Options(joint_effects=names)).validation
        assert report is not None  # validation poses were given
        held_out[name] = float(report["after"]["dp"])
    return held_out


def plot(
    results: list[CalibrationResult], calibration: Measurements, validation: Measurements, out: Path
) -> None:
    out.mkdir(parents=True, exist_ok=True)
    before = np.linalg.norm(residuals(validation, extend(parameters_from_mapping({}))), axis=1)
    order = np.argsort(before)
    x = np.arange(len(order), dtype=float)
    series = {"before": (x, before[order])}
    series.update(
        {
            r.method: (x, np.linalg.norm(residuals(validation, r.vector), axis=1)[order])
            for r in results
        }
    )
    plot_pose_errors(
        out / "error_per_pose.svg", series, "held-out pose (sorted by error before calibration)"
    )
    plot_influence(influence(calibration.q_deg), out / "influence.svg", len(calibration))
    print(f"plots written to {out}/error_per_pose.svg and {out}/influence.svg")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--passes", type=int, default=1, help="passes of the paper's methods")
    parser.add_argument("--plots", type=Path, help="directory for the figures")
    args = parser.parse_args()

    cube = largest_cube(STOCK_WORKSPACE)
    print(
        f"ISO 9283 cube: side {cube.side:.0f} mm, corner {np.round(cube.corner, 1).tolist()} mm "
        "(nominal base frame); 118 calibration + 118 held-out poses, "
        "sigma 0.01 mm, quantised encoders"
    )
    results, calibration, validation = run(args.seed, args.passes)
    print(calibration_report(results))
    table = {"before": results[0].calibration_error["before"]}
    table.update({r.method: r.calibration_error["after"] for r in results})
    print()
    print(error_table(table, "on the 118 calibration poses (the paper's Table 4 averages these)"))
    print()
    print(error_table(PAPER_TABLE4, "the paper's Table 4, measured on the real arm"))

    mean = influence(calibration.q_deg).mean_mm
    print("\naverage influence over the calibration poses (paper Fig. 3), mm:")
    print("  " + "  ".join(f"{n} {mean[PARAMETER_NAMES.index(n)]:.3f}" for n in PAPER_PARAMETERS))
    beyond = beyond_geometry(args.seed)
    print(
        "\nbeyond the paper: with the truth file's backlash and deflection on, held-out mean |dP| "
        + ", ".join(f"{name} {dp:.4f} mm" for name, dp in beyond.items())
    )
    if args.plots:
        plot(results, calibration, validation, args.plots)
    return 0


if __name__ == "__main__":
    sys.exit(main())
