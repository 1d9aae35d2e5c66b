"""FK and IK fast paths against the code they replaced, IK success over the workspace, and how
``calibrate`` scales with the number of poses (groups ``kinematics`` and ``scaling``).

FK: ``forward_kinematics`` of the calibrated model (Table 2, betas included, so every elementary
step is exercised) against the general elementary walk, which was ``forward_kinematics`` before
issue 15 and is still the path of per-configuration parameters and of the Jacobian; the two are
interleaved, same configurations, ``--repeat`` runs each.

IK of one target: targets are the tool points of random in-limit configurations (the joint
ranges shrunk by 10 %, so most have a solution), with the wrist pitch and roll of the
configuration they came from. Each target is solved by the scalar path (what
``inverse_kinematics`` does with one target) and by the vectorised path on the same single target
(what it did before issue 15), one call per target; the two paths take turns, all targets per
turn, for three rounds, so both see the same machine. The figures are medians over the calls.
Success: four times as many targets drawn the same way, each through both paths: the fraction
solved within limits, the worst residual of the solved ones, and whether the paths agree.

Scaling: ``calibrate`` (``identify`` with lm and the paper's 17 candidates, as ``katanad
calibrate`` runs it) on 118, 1 180 and 11 800 simulated poses (1, 10 and 100 ISO 9283 pose sets
of 118 with different seeds, truth = Table 2). Time: in-process median of ``--repeat`` runs;
memory: the peak of numpy's and Python's allocations during the call (``tracemalloc``), and the
peak RSS and wall time of the real ``katanad calibrate FILE.csv`` process (which also holds out
20 % and writes its report).
"""

from __future__ import annotations

import statistics
import sys
import tempfile
import time
import tracemalloc
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
from bench_campaign import ROOT, peak_rss_mib
from bench_timing import Table, fmt_ms, measure, measure_interleaved, ratio

from katanad.arm.coding import STOCK_LIMITS_DEG
from katanad.calibration.identify import Options, identify
from katanad.interchange.csv import write_measurements
from katanad.kinematics import forward, inverse
from katanad.kinematics.forward import forward_kinematics
from katanad.kinematics.model import NOMINAL, PAPER_TABLE2, parameters_from_mapping
from katanad.poses.iso9283 import WorkspaceLimits, cube_poses
from katanad.simulation import simulate_measurements

#: Where a stock Katana 450 reaches (its joint ranges, the plan defaults).
STOCK_WORKSPACE = WorkspaceLimits.of(STOCK_LIMITS_DEG)


def shrunk(factor: float) -> tuple[np.ndarray, np.ndarray]:
    """A stock arm's joint ranges shrunk about their middles by ``factor``."""
    middle = STOCK_LIMITS_DEG.mean(axis=1)
    half = (STOCK_LIMITS_DEG[:, 1] - STOCK_LIMITS_DEG[:, 0]) / 2 * factor
    return middle - half, middle + half


IK_TOLERANCE_MM = 1e-6
IK_ROUNDS = 3
FK_SIZES = (1, 118, 100_000)
LM = Options("lm")
SCALING_SETS = (1, 10, 100)
MODELS = {"nominal": NOMINAL, "calibrated (Table 2)": parameters_from_mapping(PAPER_TABLE2)}
IKCall = Callable[[int], inverse.IKResult]


def fk_table(repeat: int, rng: np.random.Generator) -> tuple[Table, dict[str, Any]]:
    params = MODELS["calibrated (Table 2)"]
    table = Table(
        "FK of the calibrated model: forward_kinematics against the general walk (before)",
        ["configurations", "path", "median ms", "min..max ms", "per FK us", "faster by"],
    )
    headline: dict[str, Any] = {}
    for n in FK_SIZES:
        q = rng.uniform(STOCK_LIMITS_DEG[:, 0], STOCK_LIMITS_DEG[:, 1], (n, 5))
        timings = measure_interleaved(
            {
                "forward_kinematics": partial(forward_kinematics, q, params),
                "general walk (before)": partial(forward._walk, q, params, False),
            },
            repeat,
        )
        fast, before = timings["forward_kinematics"], timings["general walk (before)"]
        for name, timing in timings.items():
            faster = ratio(before, fast) if timing is fast else ""
            table.add(
                f"{n:,}".replace(",", " "),
                name,
                timing.ms(),
                timing.spread(),
                timing.per(n),
                faster,
            )
        headline[f"fk paths {n}"] = (fast, before)
    return table, headline


def _workspace_targets(
    params: np.ndarray, count: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    q = rng.uniform(*shrunk(0.9), (count, 5))
    return forward_kinematics(q, params).position, q[:, 1:4].sum(axis=1), q[:, 4]


def _ik_paths(
    params: np.ndarray, targets: np.ndarray, pitch: np.ndarray, roll: np.ndarray
) -> dict[str, IKCall]:
    def scalar(k: int) -> inverse.IKResult:
        return inverse.inverse_kinematics(
            targets[k], pitch[k], roll[k], params, limits_deg=STOCK_LIMITS_DEG
        )

    def vectorised(k: int) -> inverse.IKResult:
        rows = slice(k, k + 1)
        return inverse._solve_many(
            targets[rows],
            pitch[rows],
            roll[rows],
            params,
            inverse._ranges(STOCK_LIMITS_DEG),
            0.0,
            IK_TOLERANCE_MM,
            20,
        )

    return {"scalar path": scalar, "vectorised path (before)": vectorised}


def ik_tables(rng: np.random.Generator, count: int = 300) -> tuple[list[Table], dict[str, Any]]:
    timing = Table(
        f"IK of one target to {IK_TOLERANCE_MM:g} mm ({count} workspace targets, one call "
        f"per target and round, {IK_ROUNDS} rounds)",
        ["model", "path", "median ms", "90th percentile ms", "max ms", "scalar faster by"],
        notes=[
            "vectorised path (before): the same targets one at a time through the vectorised "
            "code, which is what inverse_kinematics ran for a single target before issue 15"
        ],
    )
    success = Table(
        f"IK success over the workspace ({count * 4} targets from random in-limit configurations)",
        ["model", "path", "solved", "worst residual mm", "agreement"],
    )
    headline: dict[str, Any] = {}
    for model, params in MODELS.items():
        targets, pitch, roll = _workspace_targets(params, count, rng)
        paths = _ik_paths(params, targets, pitch, roll)
        times: dict[str, list[float]] = {name: [] for name in paths}
        for call in paths.values():
            call(0)  # warm-up (the link transforms of this model are computed once here)
        for _ in range(IK_ROUNDS):
            for name, call in paths.items():
                for k in range(count):
                    start = time.perf_counter()
                    call(k)
                    times[name].append(time.perf_counter() - start)
        medians = {name: statistics.median(t) for name, t in times.items()}
        for name, t in times.items():
            ordered = sorted(t)
            faster = (
                "" if name == "scalar path" else f"{medians[name] / medians['scalar path']:.1f}x"
            )
            timing.add(
                model,
                name,
                fmt_ms(medians[name]),
                fmt_ms(ordered[int(0.9 * len(ordered))]),
                fmt_ms(ordered[-1]),
                faster,
            )
        headline[f"ik one {model}"] = medians

        targets, pitch, roll = _workspace_targets(params, count * 4, rng)
        one = [
            inverse.inverse_kinematics(
                targets[k], pitch[k], roll[k], params, limits_deg=STOCK_LIMITS_DEG
            )
            for k in range(len(targets))
        ]
        ok_one = np.array([r.ok[0] for r in one])
        q_one = np.concatenate([r.q for r in one])
        residual_one = np.array([r.residual_mm[0] for r in one])
        many = inverse.inverse_kinematics(targets, pitch, roll, params, limits_deg=STOCK_LIMITS_DEG)
        same_ok = int(np.sum(ok_one == many.ok))
        both = ok_one & many.ok
        dq = float(np.abs(q_one[both] - many.q[both]).max()) if both.any() else float("nan")
        for name, ok, residual in (
            ("scalar path", ok_one, residual_one),
            ("vectorised path", many.ok, many.residual_mm),
        ):
            worst = float(residual[ok].max()) if ok.any() else float("nan")
            agreement = (
                f"same verdict on {same_ok}/{len(ok)}, max |dq| {dq:.1e} deg"
                if name == "scalar path"
                else ""
            )
            success.add(model, name, f"{ok.mean():.2%}", f"{worst:.1e}", agreement)
            headline[f"ik success {model} {name}"] = (float(ok.mean()), worst)
    return [timing, success], headline


# -- scaling ----------------------------------------------------------------------------------


def scaling_table(repeat: int) -> tuple[Table, dict[str, Any]]:
    truth = parameters_from_mapping(PAPER_TABLE2)
    table = Table(
        "calibrate (lm, paper's 17 candidates) against the number of poses",
        [
            "poses",
            "identify median ms",
            "per pose us",
            "identify peak traced MiB",
            "katanad calibrate wall s",
            "katanad calibrate peak RSS MiB",
        ],
        notes=[
            "the CLI figures include the interpreter and the CLI's imports (about 1 s and "
            "88 MiB on their own, see the peak RSS table), its 20 % hold-out and report"
        ],
    )
    headline: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for sets in SCALING_SETS:
            q = np.concatenate(
                [cube_poses(STOCK_WORKSPACE, 118, seed=seed).q_deg for seed in range(1, sets + 1)]
            )
            data, _ = simulate_measurements(q, truth, np.random.default_rng(sets))
            timing = measure(partial(identify, data, options=LM), repeat)
            tracemalloc.start()
            identify(data, options=LM)
            peak_mib = tracemalloc.get_traced_memory()[1] / 2**20
            tracemalloc.stop()
            csv = Path(tmp) / f"poses-{len(q)}.csv"
            write_measurements(csv, data)
            start = time.perf_counter()
            rss = peak_rss_mib([sys.executable, "-m", "katanad", "calibrate", str(csv)], ROOT)
            wall = time.perf_counter() - start
            table.add(
                f"{len(q):,}".replace(",", " "),
                timing.ms(),
                timing.per(len(q)),
                f"{peak_mib:.1f}",
                f"{wall:.2f}",
                f"{rss:.0f}",
            )
            headline[f"scaling {len(q)}"] = (timing, peak_mib, rss)
    return table, headline
