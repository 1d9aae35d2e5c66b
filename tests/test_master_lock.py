"""The one-master locks on their own: robot and bus, in-process (flock conflicts between two open
files of one process exactly as between two processes)."""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import pytest

from katanad.campaign.lock import RobotLock, bus_identity, bus_lock_name
from katanad.errors import FaultError
from katanad.plan import BusPlan


@pytest.fixture(autouse=True)
def lock_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[Path]:
    monkeypatch.setenv("KATANAD_LOCK_DIR", str(tmp_path))
    yield tmp_path


def socketcand(host: str | None, port: int = 29536, channel: str = "can0") -> BusPlan:
    return BusPlan(kind="can", interface="socketcand", channel=channel, host=host, port=port)


def test_a_socketcand_bus_has_one_identity_whatever_the_loopback_name() -> None:
    names = {bus_identity(socketcand(host)) for host in ("localhost", "127.0.0.1", None, "::1")}
    assert names == {"socketcand can0 at 127.0.0.1:29536"}
    assert bus_identity(socketcand("localhost", port=29537)) != bus_identity(socketcand(None))
    assert bus_identity(socketcand(None, channel="can1")) != bus_identity(socketcand(None))
    assert bus_identity(BusPlan(kind="can", interface="socketcan")) == "socketcan can0"
    assert bus_identity(BusPlan(kind="emulator")) is None  # a private channel: nobody else's bus


def test_a_bus_lock_file_stays_in_the_lock_directory_and_names_never_collide() -> None:
    hostile = bus_lock_name("socketcan ../../etc/passwd")
    assert "/" not in hostile and hostile.startswith("katanad-bus-") and hostile.endswith(".lock")
    assert bus_lock_name("slcan a/b") != bus_lock_name("slcan a_b") != bus_lock_name("slcan a-b")
    assert len(bus_lock_name("virtual " + "x" * 500)) < 120


def test_another_robot_on_a_held_bus_is_refused_naming_the_holder_and_the_bus_lock(
    lock_dir: Path,
) -> None:
    with RobotLock("katana-a", socketcand("127.0.0.1")):
        with pytest.raises(FaultError) as refused, RobotLock("katana-b", socketcand("localhost")):
            pass
        message = str(refused.value)
        assert message.startswith(
            f"bus socketcand can0 at 127.0.0.1:29536 is in use by katanad pid {os.getpid()} "
            f"for robot katana-a (bus lock {lock_dir}/katanad-bus-"
        ), message
        assert message.endswith("); one master per bus")
        # The refused one let go of its robot lock: katana-b is free on another bus.
        with RobotLock("katana-b", socketcand("127.0.0.1", port=29999)):
            pass
    with RobotLock("katana-b", socketcand("localhost")):  # free again once the holder let go
        pass


def test_the_same_robot_on_another_bus_is_refused_naming_the_robot_lock(lock_dir: Path) -> None:
    with (
        RobotLock("katana-a", socketcand(None)),
        pytest.raises(FaultError) as refused,
        RobotLock("katana-a", BusPlan(kind="emulator")),
    ):
        pass
    assert str(refused.value) == (
        f"robot katana-a is in use by katanad pid {os.getpid()} "
        f"(robot lock {lock_dir}/katanad-katana-a.lock); one master per robot"
    )


def test_in_process_emulators_of_two_robots_do_not_share_a_bus_lock(lock_dir: Path) -> None:
    with (
        RobotLock("katana-a", BusPlan(kind="emulator")),
        RobotLock("katana-b", BusPlan(kind="emulator")),
    ):
        assert sorted(p.name for p in lock_dir.iterdir()) == [
            "katanad-katana-a.lock",
            "katanad-katana-b.lock",
        ]
