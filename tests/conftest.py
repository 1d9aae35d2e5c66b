"""Shared fixtures: simulated Table 2 measurements, this run's private lock directory, and one
`katanad serve` (with a Zenoh client session) per service test module."""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import zenoh
from service_fixtures import Service, ask, start_service, stop_service
from stock_arm import STOCK_WORKSPACE

from katanad.calibration.problem import Measurements
from katanad.kinematics.model import PAPER_TABLE2, FloatArray, parameters_from_mapping
from katanad.poses.iso9283 import cube_poses
from katanad.simulation import simulate_measurements
from katanad.telemetry import session_config


@pytest.fixture(scope="session", autouse=True)
def private_lock_directory(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """This run's one-master locks in a directory of its own (inherited by every CLI and service
    subprocess): another test run on the machine, or a real katanad, never holds them."""
    directory = tmp_path_factory.mktemp("locks")
    previous = os.environ.get("KATANAD_LOCK_DIR")
    os.environ["KATANAD_LOCK_DIR"] = str(directory)
    try:
        yield directory
    finally:
        if previous is None:
            del os.environ["KATANAD_LOCK_DIR"]
        else:
            os.environ["KATANAD_LOCK_DIR"] = previous


@pytest.fixture(scope="session")
def table2_truth() -> FloatArray:
    return parameters_from_mapping(PAPER_TABLE2)


@pytest.fixture(scope="session")
def simulated(table2_truth: FloatArray) -> tuple[Measurements, Measurements]:
    """(calibration, validation): 118 and 60 cube poses, sigma 0.01 mm, quantised encoders."""
    rng = np.random.default_rng(20171)
    calibration, _ = simulate_measurements(
        cube_poses(STOCK_WORKSPACE, 118, seed=1).q_deg, table2_truth, rng
    )
    validation, _ = simulate_measurements(
        cube_poses(STOCK_WORKSPACE, 60, seed=2).q_deg, table2_truth, rng
    )
    return calibration, validation


#: Each test's last measured time (setup, call and teardown, s), kept by every run for
#: ``--quick`` (``make check``): a file of this checkout's, never committed.
DURATIONS = Path(__file__).resolve().parents[1] / ".pytest-durations.json"
#: ``--quick`` leaves out the tests that took this long or longer when last run.
QUICK_S = 1.0
_measured: dict[str, float] = {}


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption(
        "--skip-soak", action="store_true", help="leave out the soak test (CI runs it)"
    )
    parser.addoption(
        "--quick",
        action="store_true",
        help=f"only the tests that took under {QUICK_S:g} s when last run (and new ones)",
    )


def _last_durations() -> dict[str, float]:
    try:
        loaded = json.loads(DURATIONS.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    return {str(k): float(v) for k, v in loaded.items()} if isinstance(loaded, dict) else {}


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    kept = items
    if config.getoption("--skip-soak"):
        kept = [item for item in kept if item.get_closest_marker("soak") is None]
    if config.getoption("--quick"):
        last = _last_durations()
        kept = [item for item in kept if last.get(item.nodeid, 0.0) < QUICK_S]
    if len(kept) != len(items):
        config.hook.pytest_deselected(items=[item for item in items if item not in kept])
        items[:] = kept


def pytest_runtest_logreport(report: pytest.TestReport) -> None:
    # On the controller with pytest-xdist too: the workers' reports come back to it.
    _measured[report.nodeid] = _measured.get(report.nodeid, 0.0) + report.duration


def pytest_sessionfinish(session: pytest.Session) -> None:
    if _measured and not hasattr(session.config, "workerinput"):  # the controller writes
        DURATIONS.write_text(json.dumps(_last_durations() | _measured, indent=0), "utf-8")


# -- one `katanad serve` per service test module, and a Zenoh client session to it ----------------


@pytest.fixture(scope="module")
def workdir() -> Iterator[Path]:
    # Short, so the notify socket's path stays well under the 108-byte sun_path limit.
    path = Path(tempfile.mkdtemp(prefix="katanad-svc-"))
    try:
        yield path
    finally:
        shutil.rmtree(path, ignore_errors=True)


@pytest.fixture(scope="module")
def service(workdir: Path) -> Iterator[Service]:
    started = start_service(workdir)
    try:
        yield started
    finally:
        stop_service(started)


@pytest.fixture(scope="module")
def session(service: Service) -> Iterator[zenoh.Session]:
    s = zenoh.open(session_config(connect=[service.endpoint], multicast_scouting=False))
    try:
        ask(s, "status")  # connected and routed before any test counts replies
        yield s
    finally:
        s.close()  # type: ignore[no-untyped-call]
