"""katanad against peer libraries on the same data: roboticstoolbox-python and pybotics.

The Katana as a modified-DH robot for the peers: links 1..5 are ``Rx(alpha_{i-1}) Tx(a_{i-1})
Rz(q_i + theta_i) Tz(d_i)``; joints 3 and 4 are Hayati in katanad's model, which with beta = 0 is
the same transform with d = 0; joint 6 (``Rx(alpha5) Tx(a5) Tz(d6)``, no joint) is the peers'
tool transform. Before anything is timed, each peer's FK is checked against katanad's at random
configurations (``check_models``): a benchmark of a wrong model is worthless, so a mismatch
aborts the run.

Calibration: one simulated data set (katanad.simulation, truth = the paper's Table 2 with
beta2 = beta3 = 0, which MDH can express), 118 calibration poses and 118 held-out poses. katanad
runs ``identify`` (lm); pybotics runs its own calibration routine the way its calibration example
does: an ``OptimizationHandler`` with masks of the parameters to identify and
``scipy.optimize.least_squares`` on ``optimize_accuracy`` (the per-pose position error norms),
from the nominal model, with finite-difference Jacobians. Both identify the same parameters: the
ones katanad's rank analysis keeps (pybotics has no such analysis; it is given katanad's set).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from typing import Any

import numpy as np
from bench_timing import Table, measure_interleaved, ratio

from katanad.arm.coding import STOCK_LIMITS_DEG
from katanad.calibration.identify import CalibrationResult, Options, identify
from katanad.calibration.problem import Measurements
from katanad.kinematics.forward import forward_kinematics
from katanad.kinematics.model import (
    INDEX,
    NOMINAL,
    PAPER_PARAMETERS,
    PAPER_TABLE2,
    FloatArray,
    parameters_from_mapping,
)
from katanad.poses.iso9283 import WorkspaceLimits, cube_poses
from katanad.simulation import simulate_measurements

#: Where a stock Katana 450 reaches (its joint ranges, the plan defaults).
STOCK_WORKSPACE = WorkspaceLimits.of(STOCK_LIMITS_DEG)


#: The MDH links 1..5 as (alpha_{i-1}, a_{i-1}, theta_i, d_i) names; None: d = 0 (Hayati links).
MDH_LINKS: tuple[tuple[str, str, str, str | None], ...] = (
    ("alpha0", "a0", "theta1", "d1"),
    ("alpha1", "a1", "theta2", "d2"),
    ("alpha2", "a2", "theta3", None),
    ("alpha3", "a3", "theta4", None),
    ("alpha4", "a4", "theta5", "d5"),
)
#: katanad's tool parameters as entries of pybotics' tool vector (x, y, z, rx, ry, rz): with
#: alpha5 near 90 deg, a5 moves the tool point along x, d6 along -y and alpha5 along z.
TOOL_ENTRY = {"a5": 0, "d6": 1, "alpha5": 2}
FK_SIZES = (1, 118, 100_000)
FK_TOLERANCE_MM = 1e-9
#: The calibration truth: Table 2 without the beta errors modified DH cannot express.
MDH_TRUTH = {**PAPER_TABLE2, "beta2": 0.0, "beta3": 0.0}
#: The candidates both libraries get: the paper's 17 without the two betas.
MDH_CANDIDATES = tuple(n for n in PAPER_PARAMETERS if not n.startswith("beta"))


class ModelMismatchError(RuntimeError):
    """A peer's model of the Katana does not reproduce katanad's forward kinematics."""


def peer_versions() -> dict[str, str]:
    """Installed versions of the peers, or why they cannot be imported."""
    out = {}
    for name, module in (
        ("roboticstoolbox-python", "roboticstoolbox"),
        ("spatialmath-python", "spatialmath"),
        ("pybotics", "pybotics"),
    ):
        try:
            importlib.import_module(module)
        except Exception as exc:  # any import failure is reported, not raised
            out[name] = f"not importable: {type(exc).__name__}: {exc}"
            continue
        from importlib.metadata import version

        out[name] = version(name)
    return out


def _available(module: str) -> bool:
    try:
        importlib.import_module(module)
    except Exception:
        return False
    return True


# -- the Katana as an MDH robot ---------------------------------------------------------------


def mdh_table(params: FloatArray) -> FloatArray:
    """Rows (alpha rad, a mm, theta offset rad, d mm) of links 1..5; refuses beta errors."""
    if params[INDEX["beta2"]] != 0.0 or params[INDEX["beta3"]] != 0.0:
        raise ValueError("modified DH cannot express beta2/beta3 errors")
    rows = [
        [
            np.radians(params[INDEX[alpha]]),
            params[INDEX[a]],
            np.radians(params[INDEX[theta]]),
            0.0 if d is None else params[INDEX[d]],
        ]
        for alpha, a, theta, d in MDH_LINKS
    ]
    return np.array(rows)


def tool_matrix(params: FloatArray) -> FloatArray:
    """Joint 6 as a fixed flange-to-tool transform: Rx(alpha5) Tx(a5) Tz(d6)."""
    alpha = np.radians(params[INDEX["alpha5"]])
    c, s = np.cos(alpha), np.sin(alpha)
    a5, d6 = params[INDEX["a5"]], params[INDEX["d6"]]
    return np.array(
        [[1.0, 0.0, 0.0, a5], [0.0, c, -s, -s * d6], [0.0, s, c, c * d6], [0.0, 0.0, 0.0, 1.0]]
    )


def rtb_robot(params: FloatArray) -> Any:
    import roboticstoolbox as rtb
    from spatialmath import SE3

    links = [
        rtb.RevoluteMDH(alpha=alpha, a=a, offset=theta, d=d)
        for alpha, a, theta, d in mdh_table(params)
    ]
    return rtb.DHRobot(links, tool=SE3(tool_matrix(params)), name="Katana 450")


def pybotics_robot(params: FloatArray) -> Any:
    from pybotics.kinematic_chain import MDHKinematicChain
    from pybotics.robot import Robot
    from pybotics.tool import Tool

    return Robot(MDHKinematicChain(mdh_table(params)), tool=Tool(tool_matrix(params)))


def _rtb_dh_fk(robot: Any) -> Callable[[FloatArray], FloatArray]:
    """roboticstoolbox's ``DHRobot.fkine``: its per-configuration loop over the links."""
    return lambda q_rad: np.asarray(robot.fkine(q_rad).A)


def _rtb_ets_fk(robot: Any) -> Callable[[FloatArray], FloatArray]:
    """roboticstoolbox's compiled ETS ``fkine`` of the same robot (its fast path)."""
    ets = robot.ets()
    return lambda q_rad: np.asarray(ets.fkine(q_rad).A)


def _pybotics_fk(robot: Any) -> Callable[[FloatArray], FloatArray]:
    """pybotics' ``Robot.fk``, one configuration per call (it has no batch FK)."""
    return lambda q_rad: np.array([robot.fk(q) for q in q_rad])


def peer_fk(params: FloatArray) -> dict[str, Callable[[FloatArray], FloatArray]]:
    """Each importable peer's FK of ``params``: radians (N, 5) -> 4x4 poses (N, 4, 4)."""
    out = {}
    if _available("roboticstoolbox"):
        robot = rtb_robot(params)
        out["rtb DHRobot.fkine"] = _rtb_dh_fk(robot)
        out["rtb ETS.fkine (C)"] = _rtb_ets_fk(robot)
    if _available("pybotics"):
        out["pybotics Robot.fk loop"] = _pybotics_fk(pybotics_robot(params))
    return out


def random_configurations(count: int, rng: np.random.Generator) -> FloatArray:
    q: FloatArray = rng.uniform(STOCK_LIMITS_DEG[:, 0], STOCK_LIMITS_DEG[:, 1], (count, 5))
    return q


def check_models(rng: np.random.Generator, count: int = 500) -> list[str]:
    """Every peer's FK against katanad's, nominal and MDH truth; raises on a mismatch."""
    lines = []
    q = random_configurations(count, rng)
    for label, params in (
        ("nominal", NOMINAL),
        ("Table 2 without betas", parameters_from_mapping(MDH_TRUTH)),
    ):
        ours = forward_kinematics(q, params)
        for name, fk in peer_fk(params).items():
            poses = fk(np.radians(q)).reshape(count, 4, 4)
            dp = float(np.abs(poses[:, :3, 3] - ours.position).max())
            dr = float(np.abs(poses[:, :3, :3] - ours.rotation).max())
            if not dp < FK_TOLERANCE_MM:
                raise ModelMismatchError(
                    f"{name} ({label}): tool point differs from katanad's by {dp:.3g} mm"
                )
            lines.append(
                f"{name}, {label}: max |dp| {dp:.1e} mm, max |dR| {dr:.1e} at {count} configurations"
            )
    return lines


# -- forward kinematics -------------------------------------------------------------------------


def fk_table(
    repeat: int, repeat_slow: int, rng: np.random.Generator
) -> tuple[Table, dict[str, Any]]:
    """Time per FK over 1, 118 and 100 000 configurations, katanad and each peer interleaved."""
    checks = check_models(rng)
    peers = peer_fk(NOMINAL)
    table = Table(
        "Forward kinematics of the nominal Katana (same configurations for all)",
        ["case", "configurations", "median ms", "min..max ms", "per FK us", "katanad faster by"],
        notes=[
            "katanad forward_kinematics: constant link transforms per model, then the joint "
            "rotations, in plain floats for one configuration and blocked matrix products for "
            "more (against the walk it replaced: the kinematics group's FK table)",
            "FK check before timing (aborts above 1e-9 mm): " + "; ".join(checks)
            if checks
            else "no peer importable: katanad alone",
        ],
    )
    headline: dict[str, Any] = {}
    for n in FK_SIZES:
        q = random_configurations(n, rng)
        q_rad = np.radians(q)
        cases: dict[str, Callable[[], object]] = {
            "katanad forward_kinematics": partial(forward_kinematics, q)
        }
        cases.update({name: partial(fk, q_rad) for name, fk in peers.items()})
        slow = n > 1000
        timings = measure_interleaved(cases, repeat_slow if slow else repeat, warmup=not slow)
        ours = timings["katanad forward_kinematics"]
        for name, timing in timings.items():
            faster = "" if timing is ours else ratio(timing, ours)
            table.add(name, f"{n:,}", timing.ms(), timing.spread(), timing.per(n), faster)
            headline[f"fk {n} {name}"] = timing
    return table, headline


# -- calibration --------------------------------------------------------------------------------


@dataclass(frozen=True)
class CalibrationData:
    calibration: Measurements
    validation: Measurements


def calibration_data(seed: int = 1) -> CalibrationData:
    truth = parameters_from_mapping(MDH_TRUTH)
    rng = np.random.default_rng(seed)
    calibration, _ = simulate_measurements(
        cube_poses(STOCK_WORKSPACE, 118, seed=seed).q_deg, truth, rng
    )
    validation, _ = simulate_measurements(
        cube_poses(STOCK_WORKSPACE, 118, seed=seed + 1).q_deg, truth, rng
    )
    return CalibrationData(calibration, validation)


def pybotics_masks(identified: list[str]) -> tuple[list[bool], list[bool]]:
    """pybotics' kinematic-chain (5 links x alpha, a, theta, d) and tool masks of katanad names."""
    chain = [False] * (4 * len(MDH_LINKS))
    tool = [False] * 6
    for name in identified:
        if name in TOOL_ENTRY:
            tool[TOOL_ENTRY[name]] = True
            continue
        for k, link in enumerate(MDH_LINKS):
            if name in link:
                chain[4 * k + link.index(name)] = True
                break
        else:
            raise ValueError(f"{name} has no place in the MDH model")
    return chain, tool


def pybotics_calibrate(data: Measurements, identified: list[str]) -> Any:
    """pybotics' calibration from the nominal model; returns the calibrated pybotics Robot."""
    import scipy.optimize
    from pybotics.optimization import OptimizationHandler, optimize_accuracy

    chain, tool = pybotics_masks(identified)
    handler = OptimizationHandler(
        robot=pybotics_robot(NOMINAL), kinematic_chain_mask=chain, tool_mask=tool, world_mask=False
    )
    x0 = handler.generate_optimization_vector()
    result = scipy.optimize.least_squares(
        fun=optimize_accuracy, x0=x0, args=(handler, np.radians(data.q_deg), data.position_mm)
    )
    handler.apply_optimization_vector(result.x)
    return handler.robot


def pybotics_error(robot: Any, data: Measurements) -> float:
    """Mean |dP| in mm of a pybotics robot on ``data`` (pybotics' own error function)."""
    from pybotics.optimization import compute_absolute_errors

    errors = compute_absolute_errors(np.radians(data.q_deg), data.position_mm, robot)
    return float(np.mean(errors))


def calibration_table(repeat_slow: int) -> tuple[Table, dict[str, Any]]:
    """lm against pybotics on the same 118 poses, same held-out 118, same parameters."""
    data = calibration_data()
    cal, val = data.calibration, data.validation
    same = Options("lm", candidates=MDH_CANDIDATES)
    reference = identify(cal, val, same)
    identified = list(reference.identifiability.identified)
    cases: dict[str, Callable[[], object]] = {
        "katanad lm (same parameters)": lambda: identify(cal, val, same),
        "katanad lm (paper's 17 candidates)": lambda: identify(cal, val, Options("lm")),
    }
    if _available("pybotics"):
        cases["pybotics least_squares"] = lambda: pybotics_calibrate(cal, identified)
    timings = measure_interleaved(cases, repeat_slow)

    def katanad_error(result: CalibrationResult) -> float:
        assert result.validation is not None
        return float(result.validation["after"]["dp"])

    errors = {
        "katanad lm (same parameters)": katanad_error(reference),
        "katanad lm (paper's 17 candidates)": katanad_error(identify(cal, val, Options("lm"))),
    }
    if "pybotics least_squares" in cases:
        errors["pybotics least_squares"] = pybotics_error(pybotics_calibrate(cal, identified), val)
    before = float(reference.validation["before"]["dp"]) if reference.validation else float("nan")
    ours = timings["katanad lm (same parameters)"]
    table = Table(
        "Calibration on 118 simulated poses (truth: Table 2 without betas), 118 held out",
        ["case", "median ms", "min..max ms", "held-out mean |dP| mm", "katanad faster by"],
        notes=[
            f"held-out mean |dP| before calibration (nominal model): {before:.3f} mm",
            f"identified by both ({len(identified)}): {', '.join(identified)}",
            "katanad's figure includes its rank analysis, standard errors and held-out report",
        ],
    )
    for name, timing in timings.items():
        faster = "" if timing is ours else ratio(timing, ours)
        table.add(name, timing.ms(), timing.spread(), f"{errors[name]:.4f}", faster)
    headline: dict[str, Any] = {f"calibration {name}": t for name, t in timings.items()}
    headline.update({f"held-out {name}": e for name, e in errors.items()})
    return table, headline
