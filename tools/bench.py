"""Benchmarks of the calibration core (not timed tests: the machine is shared and noisy).

Each case runs ``--repeat`` times after one warm-up; the median and the spread (min..max) are
printed. Compare figures measured in the same run only.

    python tools/bench.py [--repeat N] [--markdown]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections.abc import Callable

import numpy as np

from katanad.calibration.identify import Options, identify
from katanad.calibration.influence import influence
from katanad.kinematics.forward import forward_kinematics, linearise
from katanad.kinematics.inverse import inverse_kinematics
from katanad.kinematics.model import JOINT_LIMITS, PAPER_TABLE2, parameters_from_mapping
from katanad.poses.iso9283 import cube_poses, largest_cube
from katanad.simulation import simulate_measurements

Case = tuple[str, Callable[[], object], str]


def cases() -> list[Case]:
    truth = parameters_from_mapping(PAPER_TABLE2)
    rng = np.random.default_rng(0)
    poses = cube_poses(118, seed=1)
    data, _ = simulate_measurements(poses.q_deg, truth, rng)
    q100k = rng.uniform(JOINT_LIMITS[:, 0], JOINT_LIMITS[:, 1], (100_000, 5))
    pitch = poses.q_deg[:, 1:4].sum(axis=1)
    return [
        ("FK, 1 configuration", lambda: forward_kinematics(poses.q_deg[:1]), "-"),
        ("FK, 118 configurations", lambda: forward_kinematics(poses.q_deg), "-"),
        ("FK, 100 000 configurations", lambda: forward_kinematics(q100k), "< 100 ms"),
        ("FK + Jacobian, 118 configurations", lambda: linearise(poses.q_deg), "-"),
        (
            "IK, 118 targets (batch)",
            lambda: inverse_kinematics(poses.targets_mm, pitch, poses.q_deg[:, 4]),
            "-",
        ),
        ("influence analysis, 118 poses", lambda: influence(poses.q_deg), "-"),
        ("identify lm, 118 poses", lambda: identify(data, options=Options("lm")), "< 50 ms"),
        (
            "identify standard, 118 poses",
            lambda: identify(data, options=Options("standard")),
            "< 1 s",
        ),
        (
            "identify influence, 118 poses",
            lambda: identify(data, options=Options("influence")),
            "< 1 s",
        ),
        ("largest ISO 9283 cube (uncached)", lambda: largest_cube.__wrapped__(), "-"),
    ]


def measure(fn: Callable[[], object], repeat: int) -> list[float]:
    fn()
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return times


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=15)
    parser.add_argument("--markdown", action="store_true", help="print a Markdown table")
    args = parser.parse_args()
    rows = []
    for name, fn, target in cases():
        times = measure(fn, args.repeat)
        rows.append((name, statistics.median(times), min(times), max(times), target))
    if args.markdown:
        print("| case | median ms | min..max ms | target |\n|---|---:|---:|---|")
        for name, med, lo, hi, target in rows:
            print(f"| {name} | {med * 1e3:.3f} | {lo * 1e3:.3f}..{hi * 1e3:.3f} | {target} |")
    else:
        print(f"{'case':<38}{'median ms':>12}{'min..max ms':>22}  target")
        for name, med, lo, hi, target in rows:
            print(f"{name:<38}{med * 1e3:>12.3f}{f'{lo * 1e3:.3f}..{hi * 1e3:.3f}':>22}  {target}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
