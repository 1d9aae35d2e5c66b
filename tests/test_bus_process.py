"""``katanad emulate`` as its own process: the driver here moves the emulated arm there."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
from cli import run_python

from katanad.arm.canopen_arm import CanopenArm
from katanad.arm.coding import as_stored
from katanad.drivers.katana.config import ArmSettings, BusConfig
from katanad.kinematics.model import PAPER_TABLE2, parameters_from_mapping

ROOT = Path(__file__).resolve().parents[1]
TARGET = np.array([-20.0, 45.0, 30.0, -60.0, -120.0])


def _katanad(*args: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "katanad", *args],
        cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


@contextmanager
def emulator_process(state: Path) -> Iterator[int]:
    """Run ``katanad emulate`` on a free port; yield the port; SIGTERM must end it cleanly."""
    proc = _katanad(
        "emulate", "--can-port", "0", "--tracker-port", "0", "--speed", "0", "--state", str(state)
    )
    try:
        assert proc.stdout is not None
        ready = proc.stdout.readline()
        assert "ready" in ready, proc.stderr.read() if proc.stderr else ready
        port = int(ready.split("socketcand://127.0.0.1:")[1].split("/")[0])
        tracker_port = int(ready.split("tracker=127.0.0.1:")[1].split()[0])
        socket.create_connection(("127.0.0.1", tracker_port), timeout=2).close()
        yield port
    finally:
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=10)
    assert proc.returncode == 0, err
    assert "Traceback" not in err


def _connect(port: int) -> CanopenArm:
    """The arm on the emulator process's socketcand port, opened by ``with``."""
    bus = BusConfig("socketcand", "can0", options={"host": "127.0.0.1", "port": port})
    return CanopenArm(bus, ArmSettings(heartbeat_ms=100))


def test_driver_moves_and_calibrates_an_arm_in_another_process(tmp_path: Path) -> None:
    calibrated = parameters_from_mapping(PAPER_TABLE2)
    with emulator_process(tmp_path) as port, _connect(port) as arm:
        assert arm.needs_homing()
        arm.enable()
        arm.home()
        np.testing.assert_allclose(arm.move_to(TARGET).q_deg, TARGET, atol=0.02)
        arm.write_model(calibrated, calibration_id=42)
    with emulator_process(tmp_path) as port, _connect(port) as arm:  # power-cycled arm
        np.testing.assert_array_equal(arm.model.params, as_stored(calibrated))
        assert set(arm.model.calibration_ids.values()) == {42}
        assert arm.needs_homing()


@pytest.mark.parametrize(
    ("args", "code", "message"),
    [
        (["--speed", "-1"], 2, "--speed must be >= 0"),
        (["--truth", "/nonexistent/truth.yaml"], 2, "/nonexistent/truth.yaml"),
        (["--can-port", "PORT"], 2, "invalid int value"),
    ],
)
def test_bad_arguments_are_one_line_errors(args: list[str], code: int, message: str) -> None:
    proc = _katanad("emulate", *args)
    _, err = proc.communicate(timeout=20)
    assert proc.returncode == code
    assert message in err
    assert "Traceback" not in err


def test_busy_port_is_a_fault() -> None:
    with socket.create_server(("127.0.0.1", 0)) as busy:
        proc = _katanad("emulate", "--can-port", str(busy.getsockname()[1]), "--tracker-port", "0")
        _, err = proc.communicate(timeout=20)
    assert proc.returncode == 1
    assert "cannot listen on 127.0.0.1" in err
    assert "Traceback" not in err


#: A master in its own process on the emulator's port (argv[1]), the nodes beating every 100 ms.
#: Twice it computes for longer than 4 periods without letting go of the interpreter (a builtin
#: summing a range runs as one C call), so its notifier thread cannot take a frame meanwhile;
#: then it checks the bus every 5 ms for 200 ms.
_BUSY_MASTER = """
import sys, time
from katanad.arm.canopen_arm import CanopenArm
from katanad.drivers.katana.config import ArmSettings, BusConfig
bus = BusConfig("socketcand", "can0", options={"host": "127.0.0.1", "port": int(sys.argv[1])})
with CanopenArm(bus, ArmSettings(heartbeat_ms=100)) as arm:
    n = 1_000_000
    for _ in range(2):
        arm.check()
        time.sleep(0.2)
        while True:
            started = time.monotonic()
            sum(range(n))
            if time.monotonic() - started > 0.45:
                break
            n *= 2
        for _ in range(40):
            arm.check()
            time.sleep(0.005)
    print("every node heard", flush=True)
"""


def test_a_master_held_up_longer_than_the_heartbeat_limit_names_no_live_node_lost(
    tmp_path: Path,
) -> None:
    """A long computation, or a loaded computer that does not run the process, can hold the
    driver up for longer than the 3 silent periods that name a node lost, the nodes'
    heartbeats waiting in its socket meanwhile. The first check after it must not call the arm
    lost before the notifier has delivered them: it used to (every node 450-1050 ms unheard,
    found so in 4 runs out of 4), and ended in-process campaigns on loaded machines."""
    with emulator_process(tmp_path) as port:
        master = run_python(_BUSY_MASTER, str(port), env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert master.returncode == 0, master.stderr
    assert master.stdout == "every node heard\n"
