"""katanad's Levenberg-Marquardt (``katanad.calibration.least_squares``), which replaced
``scipy.optimize.least_squares(method="lm")`` at run time: on the fits katanad's own code hands it
(identification, the arm check) it takes scipy's steps to scipy's answer; it reaches exact
solutions; it reports running out of evaluations; ``solve_lm`` keeps its budget and progress;
and no katanad module imports scipy any more (scipy stays a test dependency, for these)."""

from __future__ import annotations

import ast
import subprocess
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from stock_arm import STOCK_WORKSPACE

import katanad.calibration.check as check
import katanad.calibration.methods as methods
from katanad.calibration.check import analyse
from katanad.calibration.identify import Options, identify
from katanad.calibration.least_squares import (
    MAX_NFEV,
    LeastSquaresResult,
    levenberg_marquardt,
)
from katanad.calibration.methods import Budget, BudgetExceededError, Indices, solve_lm
from katanad.calibration.problem import (
    EXTENDED_NAMES,
    JointEffects,
    Measurements,
    extend,
    predict,
)
from katanad.campaign.check import check_stops
from katanad.drivers.tracker import PAPER_BASE
from katanad.kinematics.forward import forward_kinematics
from katanad.kinematics.gravity import KATANA_450_LINKS, Loads, gravity_torques, tool_load
from katanad.kinematics.model import (
    BACKLASH_NAMES,
    INDEX,
    NOMINAL,
    PAPER_TABLE2,
    PARAMETER_NAMES,
    FloatArray,
    parameters_from_mapping,
)
from katanad.poses.iso9283 import cube_poses
from katanad.simulation import simulate_measurements

ROOT = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class Fit:
    """One call of the solver from katanad's code: the problem as handed over, and its result."""

    fun: Callable[[FloatArray], FloatArray]
    jac: Callable[[FloatArray], FloatArray]
    x0: FloatArray
    options: dict[str, Any]
    result: LeastSquaresResult

    def scipys(self, **options: Any) -> Any:
        """The same problem through ``scipy.optimize.least_squares``, MINPACK's lmder."""
        # Imported here: at the module's top every test worker would pay its import (a third
        # of a second) while collecting, whether or not it runs these tests.
        from scipy.optimize import least_squares

        return least_squares(
            self.fun,
            self.x0,
            jac=self.jac,
            method="lm",
            x_scale="jac",
            **(self.options | options),
        )


@pytest.fixture
def fits(monkeypatch: pytest.MonkeyPatch) -> Iterator[list[Fit]]:
    """Every fit ``solve_lm`` and the arm check run while the test does, recorded."""
    recorded: list[Fit] = []

    def record(
        fun: Callable[[FloatArray], FloatArray],
        x0: FloatArray,
        jac: Callable[[FloatArray], FloatArray],
        **options: Any,
    ) -> LeastSquaresResult:
        result = levenberg_marquardt(fun, x0, jac, **options)
        recorded.append(Fit(fun, jac, np.array(x0), options, result))
        return result

    monkeypatch.setattr(methods, "levenberg_marquardt", record)
    monkeypatch.setattr(check, "levenberg_marquardt", record)
    yield recorded


def _agree(ours: LeastSquaresResult, scipys: Any, exactly: bool = False) -> None:
    """The same answer to 1e-8, relative (absolute 1e-10 for values near zero), by the same
    steps: both converged, in the same number of evaluations give or take the last. At the end
    of a fit to 1e-12 the stopping tests compare quantities down at rounding level, and the
    rounding of the two QRs (MINPACK's pivots columns, numpy's does not) decides them: one may
    stop an evaluation before the other, or on another of the tests. ``exactly``: the same
    count and status (a fit stopped by its evaluation limit, before any test is marginal)."""
    np.testing.assert_allclose(ours.x, scipys.x, rtol=1e-8, atol=1e-10)
    assert ours.cost == pytest.approx(scipys.cost, rel=1e-8)
    assert ours.success == scipys.success
    if exactly:
        assert (ours.nfev, ours.status) == (scipys.nfev, scipys.status)
    else:
        assert abs(ours.nfev - scipys.nfev) <= 1


def _table2_poses(count: int, seed: int) -> tuple[FloatArray, FloatArray]:
    truth = parameters_from_mapping(PAPER_TABLE2)
    return cube_poses(STOCK_WORKSPACE, count, seed=seed).q_deg, truth


def _with_a_base_offset() -> Measurements:
    """118 poses seen by a tracker whose survey is 0.8 mm and 0.1 deg off."""
    q, truth = _table2_poses(118, 6)
    base = np.array([0.8, -0.5, 0.3, 0.1, 0.0, 0.0])
    position = predict(q, extend(truth, base)).position
    return Measurements(q, position + np.random.default_rng(9).normal(0, 0.01, position.shape))


EFFECTS = (*(f"compliance{j}" for j in range(2, 6)), *BACKLASH_NAMES)


def _with_joint_effects() -> Measurements:
    """118 poses of an arm that sags under a 0.5 kg tool and has play, approached from either
    side at random, as a campaign records them."""
    q, truth = _table2_poses(118, 1)
    rng = np.random.default_rng(7)
    loads = Loads((*KATANA_450_LINKS, tool_load(0.5, (0.0, 0.0, 0.0))))
    effects = JointEffects(gravity_torques(q, NOMINAL, loads), rng.choice([-1.0, 1.0], q.shape))
    hidden = np.array([0.0, 0.02, 0.015, 0.03, 0.01, 0.05, 0.08, 0.06, 0.1, 0.07])
    position = predict(q, extend(truth, effects=hidden), effects).position
    noisy = position + rng.normal(0, 0.01, position.shape)
    return Measurements(q, noisy, effects=effects)


def _a_longer_upper_arm() -> Measurements:
    """An arm that is not a Katana: its upper arm 40 mm longer (the fit starts far off)."""
    q, truth = _table2_poses(118, 1)
    truth[INDEX["a2"]] += 40.0
    position = forward_kinematics(q, truth).position
    return Measurements(q, position + np.random.default_rng(3).normal(0, 0.01, position.shape))


def _a_table2_arm() -> Measurements:
    """118 poses of the paper's Table 2 arm, 0.01 mm noise, encoder counts (conftest's)."""
    measurements, _ = simulate_measurements(*_table2_poses(118, 1), np.random.default_rng(20171))
    return measurements


CALIBRATIONS: dict[str, tuple[Callable[[], Measurements], Options]] = {
    "paper-17": (_a_table2_arm, Options()),
    "all-parameters": (_a_table2_arm, Options(candidates=PARAMETER_NAMES)),
    "base-transform": (_with_a_base_offset, Options(identify_base=True)),
    "joint-effects": (_with_joint_effects, Options(joint_effects=EFFECTS)),
    "longer-upper-arm": (_a_longer_upper_arm, Options()),
}


@pytest.mark.parametrize("name", CALIBRATIONS)
def test_identification_reaches_scipys_answer_by_scipys_steps(name: str, fits: list[Fit]) -> None:
    measurements, options = CALIBRATIONS[name]
    identify(measurements(), options=options)
    (fit,) = fits
    assert fit.options == {"xtol": 1e-12, "ftol": 1e-12, "gtol": 1e-12}
    _agree(fit.result, fit.scipys())


def _stops_seen(**fault: Any) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The check's 16 stops and where the tracker (at the paper's placement, 0.01 mm noise) saw
    a Table 2 arm's tool, with ``fault``: ``zero`` (deg, per joint), ``scale`` (joint, factor:
    it turns that much more than commanded; a negative factor is a reversed joint), ``d6``."""
    start = np.array([10.0, 60.0, -40.0, -60.0, -30.0])
    stops = check_stops(start, 5.0)
    truth = parameters_from_mapping(PAPER_TABLE2)
    q = stops.q_deg + np.asarray(fault.get("zero", np.zeros(5)))
    if "scale" in fault:
        joint, factor = fault["scale"]
        q[:, joint - 1] = start[joint - 1] + factor * (stops.q_deg[:, joint - 1] - start[joint - 1])
    truth[INDEX["d6"]] = fault.get("d6", truth[INDEX["d6"]])
    tool = forward_kinematics(q, truth).position
    seen = tool @ PAPER_BASE.rotation.T + PAPER_BASE.translation
    seen += np.random.default_rng(25).normal(0, 0.01, seen.shape)
    return stops.q_deg, seen, stops.moved


ARMS: dict[str, dict[str, Any]] = {
    "sound": {},
    "zero-off": {"zero": [0.0, 22.0, 0.0, 0.0, 0.0]},
    "wrong-gear": {"scale": (3, 1.05)},
    "reversed": {"scale": (4, -1.0)},
    "wrong-tool": {"d6": 230.0},
}


@pytest.mark.parametrize("arm", ARMS)
def test_the_arm_checks_fit_reaches_scipys_answer_by_scipys_steps(
    arm: str, fits: list[Fit]
) -> None:
    q, seen, moved = _stops_seen(**ARMS[arm])
    analyse(q, seen, moved, 5.0, np.full(3, 0.01))
    (fit,) = fits
    assert fit.options == {"max_nfev": 2000} and fit.result.success
    _agree(fit.result, fit.scipys())


@pytest.mark.parametrize("arm", ["sound", "reversed"])
def test_the_arm_checks_jacobian_is_its_residuals_derivative(arm: str, fits: list[Fit]) -> None:
    """The check fits with an analytic Jacobian where scipy differenced the residuals: central
    differences of the residuals at the start and at the solution agree with it."""
    q, seen, moved = _stops_seen(**ARMS[arm])
    analyse(q, seen, moved, 5.0, np.full(3, 0.01))
    (fit,) = fits
    for x in (fit.x0, fit.result.x):
        h = 1e-5
        numeric = np.stack(
            [(fit.fun(x + h * e) - fit.fun(x - h * e)) / (2 * h) for e in np.eye(x.size)], axis=1
        )
        np.testing.assert_allclose(fit.jac(x), numeric, rtol=0, atol=1e-6 * np.abs(numeric).max())


def test_the_check_reports_a_fit_that_does_not_converge(monkeypatch: pytest.MonkeyPatch) -> None:
    """A fit out of evaluations is no fit: the check says the points fit no Katana's model."""

    def two_evaluations(
        fun: Callable[[FloatArray], FloatArray],
        x0: FloatArray,
        jac: Callable[[FloatArray], FloatArray],
        **options: Any,
    ) -> LeastSquaresResult:
        return levenberg_marquardt(fun, x0, jac, **(options | {"max_nfev": 2}))

    monkeypatch.setattr(check, "levenberg_marquardt", two_evaluations)
    analysis = analyse(*_stops_seen(zero=[0.0, 22.0, 0.0, 0.0, 0.0]), 5.0, np.full(3, 0.01))
    assert not analysis.passed
    assert analysis.problems[0].startswith("the points do not fit a Katana's model")
    assert analysis.tool_length_mm is None


def test_noise_free_measurements_give_back_the_arm_that_made_them() -> None:
    """An exact solution is reached exactly: the Table 2 arm (its alpha5, which moves no tool
    point and is held, at nominal), measured without noise or encoder quantisation."""
    q, truth = _table2_poses(118, 1)
    truth[INDEX["alpha5"]] = NOMINAL[INDEX["alpha5"]]
    data = Measurements(q, forward_kinematics(q, truth).position)
    result = identify(data)
    np.testing.assert_allclose(result.parameters, truth, rtol=0, atol=1e-9)
    assert result.calibration_error["after"]["dp"] < 1e-9


def test_a_textbook_problem_reaches_its_exact_solution() -> None:
    """Rosenbrock's valley from (-1.2, 1), the classic test of MINPACK's lmder: (1, 1) exactly,
    where the gradient vanishes, in its 21 evaluations."""

    def valley(x: FloatArray) -> FloatArray:
        return np.array([10.0 * (x[1] - x[0] ** 2), 1.0 - x[0]])

    def slope(x: FloatArray) -> FloatArray:
        return np.array([[-20.0 * x[0], 10.0], [-1.0, 0.0]])

    result = levenberg_marquardt(valley, np.array([-1.2, 1.0]), slope)
    np.testing.assert_allclose(result.x, [1.0, 1.0], rtol=0, atol=1e-12)
    assert result.cost < 1e-24 and result.success and result.message.startswith("`gtol`")
    assert result.nfev == 21


def test_a_fit_out_of_evaluations_is_no_success(fits: list[Fit]) -> None:
    """Stopped after 3 evaluations, the fit reports it (status 0), where scipy stops."""
    measurements, options = CALIBRATIONS["longer-upper-arm"]
    identify(measurements(), options=options)
    (fit,) = fits
    short = levenberg_marquardt(fit.fun, fit.x0, fit.jac, max_nfev=3)
    assert (short.success, short.status, short.nfev) == (False, MAX_NFEV, 3)
    assert "maximum number of function evaluations" in short.message
    scipys = fit.scipys(max_nfev=3)
    assert not scipys.success
    _agree(short, scipys, exactly=True)


def _calibration() -> tuple[Measurements, Indices]:
    """The 118 simulated poses of a Table 2 arm, and the parameters identify frees there."""
    data = _a_table2_arm()
    names = identify(data).identifiability.identified
    return data, np.array([EXTENDED_NAMES.index(n) for n in names], dtype=np.intp)


def test_solve_lm_over_its_budget_raises_having_told_each_evaluation() -> None:
    data, free = _calibration()
    told: list[tuple[int, float]] = []
    x0 = extend(NOMINAL)
    with pytest.raises(BudgetExceededError, match=r"within its budget \(3 evaluations"):
        solve_lm(data, x0, free, Budget(max_evaluations=3), lambda n, e: told.append((n, e)))
    assert [n for n, _ in told] == [1, 2, 3]
    assert told[-1][1] < told[0][1]  # the start's mean error, then the fit's progress
    with pytest.raises(BudgetExceededError, match=r"\(1 evaluations"):
        solve_lm(data, x0, free, Budget(time_s=0.0))


def test_solve_lm_tells_every_evaluation_and_returns_their_number() -> None:
    data, free = _calibration()
    told: list[int] = []
    x, evaluations = solve_lm(data, extend(NOMINAL), free, progress=lambda n, _: told.append(n))
    assert told == list(range(1, evaluations + 1)) and 3 <= evaluations <= 10
    held = np.setdiff1d(np.arange(x.size), free)
    assert np.array_equal(x[held], extend(NOMINAL)[held])  # only the free parameters move


def test_improper_input_is_refused() -> None:
    def three(x: FloatArray) -> FloatArray:
        return np.array([x[0], x[1], x[0] * x[1]])

    def three_slope(x: FloatArray) -> FloatArray:
        return np.array([[1.0, 0.0], [0.0, 1.0], [x[1], x[0]]])

    with pytest.raises(ValueError, match="machine epsilon"):
        levenberg_marquardt(three, np.ones(2), three_slope, xtol=1e-20)
    with pytest.raises(ValueError, match="at least 4 residuals"):
        levenberg_marquardt(three, np.ones(4), three_slope)
    with pytest.raises(ValueError, match="not finite"):
        levenberg_marquardt(three, np.array([np.inf, 1.0]), three_slope)
    with pytest.raises(ValueError, match="Jacobian's shape"):
        levenberg_marquardt(three, np.ones(2), lambda x: three_slope(x).T)


def _imports_scipy(path: Path) -> bool:
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        names = (
            [alias.name for alias in node.names]
            if isinstance(node, ast.Import)
            else [node.module or ""]
            if isinstance(node, ast.ImportFrom)
            else []
        )
        if any(name.split(".")[0] == "scipy" for name in names):
            return True
    return False


def test_no_katanad_module_imports_scipy() -> None:
    """Importing scipy.optimize costs a process a third of a second and more; katanad's own
    modules (drivers/ and protocols/ too, which katanad/ links to) import nothing of scipy."""
    folders = ("katanad", "drivers", "protocols")
    modules = sorted({p.resolve() for f in folders for p in (ROOT / f).rglob("*.py")})
    assert len(modules) > 100
    assert [str(p.relative_to(ROOT)) for p in modules if _imports_scipy(p)] == []


def test_identifying_and_checking_load_no_scipy() -> None:
    """Nor does anything katanad imports load it on the way: a fresh interpreter that
    identifies and checks an arm holds no scipy module."""
    code = """
import sys
import numpy as np
from katanad.calibration.check import analyse
from katanad.calibration.identify import Options, identify
from katanad.calibration.problem import Measurements
from katanad.campaign.check import check_stops
from katanad.kinematics.forward import forward_kinematics
from katanad.kinematics.model import PAPER_TABLE2, parameters_from_mapping

truth = parameters_from_mapping(PAPER_TABLE2)
q = np.random.default_rng(1).uniform(-60, 60, (60, 5))
data = Measurements(q, forward_kinematics(q, truth).position)
identify(data, options=Options(identify_base=True))
stops = check_stops(np.array([10.0, 60.0, -40.0, -60.0, -30.0]), 5.0)
analyse(stops.q_deg, forward_kinematics(stops.q_deg, truth).position, stops.moved, 5.0, np.zeros(3))
print(",".join(m for m in sys.modules if m.split(".")[0] == "scipy"))
"""
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=60
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == ""
