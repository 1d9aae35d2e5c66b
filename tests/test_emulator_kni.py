"""The arm emulator's KNI front end: the stock controller's protocol over loopback TCP and a pty,
driving the same drives (and so the same true tool pose) as the CANopen nodes.

The client side is the codec of ``drivers/kni/protocol.py``; the wire is real sockets.
"""

from __future__ import annotations

import os
import socket
import time
import uuid
from collections.abc import Callable, Iterator
from functools import partial

import numpy as np
import pytest

from katanad.arm.coding import SOFT_LIMITS_COUNTS
from katanad.drivers.checksums import crc16
from katanad.drivers.emulator import kni
from katanad.drivers.emulator.arm import ArmEmulator
from katanad.drivers.emulator.kni_server import (
    REST_TIMEOUT_S,
    KniSerialServer,
    KniServer,
    open_pty,
)
from katanad.drivers.katana import cia402 as co
from katanad.drivers.katana.arm import KatanaArm
from katanad.drivers.katana.config import ArmSettings, BusConfig
from katanad.drivers.katana.encoding import ENCODER_OFFSET
from katanad.drivers.kni import protocol
from katanad.drivers.kni.errors import ControllerError, KniCrcError, KniShortFrameError
from katanad.drivers.kni.protocol import CALIBRATE_ALL, SET_ACTUAL, Flag, MotorStatus
from katanad.emulation.physics import TruthPhysics
from katanad.emulation.truth import emulator_truth

SILENCE_S = REST_TIMEOUT_S + 0.15  # longer than the controller waits for a request's rest
OFFSETS = [int(v) for v in ENCODER_OFFSET]


def make_arm(speed: float = 0.0, channel: str | None = None) -> ArmEmulator:
    physics = TruthPhysics(emulator_truth(None))
    return ArmEmulator(channel or f"katanad-kni-{uuid.uuid4().hex}", physics, speed=speed)


class Wire:
    """A KNI client over a byte stream, as KNI's own does it: a request, then its reply; after
    an error flag, the error-message request and the message it answers with."""

    def __init__(self, send: Callable[[bytes], None], receive: Callable[[int], bytes]) -> None:
        self.send = send
        self._receive = receive

    def read(self, size: int, timeout: float = 2.0) -> bytes:
        """Up to ``size`` bytes, whatever has come within ``timeout``."""
        data = b""
        deadline = time.monotonic() + timeout
        while len(data) < size and time.monotonic() < deadline:
            data += self._receive(size - len(data))
        return data

    def frame(self, packet: bytes, timeout: float = 2.0) -> bytes:
        """The reply frame (or the error flag) to ``packet``: what came within ``timeout``."""
        self.send(protocol.request(packet))
        head = self.read(len(protocol.ERROR_FLAG_FRAME), timeout)
        if head == protocol.ERROR_FLAG_FRAME or len(head) < len(protocol.ERROR_FLAG_FRAME):
            return head
        return head + self.read(protocol.reply_size(packet[0]) - len(head), timeout)

    def command(self, packet: bytes) -> bytes:
        """The checked reply data to ``packet``; ``ControllerError`` if the controller refuses."""
        try:
            return protocol.parse_reply(packet[0], self.frame(packet))
        except protocol.ControllerFlagged:
            self.send(protocol.ERROR_MESSAGE_REQUEST)
            raise protocol.parse_error_message(self.read(protocol.ERROR_MESSAGE_SIZE)) from None

    def c(self, slave: int, flag: int, position: int = 0) -> bytes:
        return self.command(b"C" + bytes([slave, flag]) + protocol.s16(position))

    def axis(self, motor: int) -> tuple[int, int, int]:
        """``D``: (status, position, velocity)."""
        data = self.command(b"D" + bytes([motor]))
        assert data[1] == motor
        return data[2], protocol.read_s16(data, 3), protocol.read_s16(data, 5)

    def statuses(self) -> list[int]:
        return list(self.command(b"N\x01\x00")[1:7])

    def positions(self) -> list[int]:
        data = self.command(b"N\x03\x00")
        return [protocol.read_s16(data, 1 + 2 * i) for i in range(6)]

    def calibrate(self) -> None:
        self.c(0, Flag.CALIBRATE, CALIBRATE_ALL)


def tcp_wire(port: int) -> tuple[Wire, socket.socket]:
    sock = socket.create_connection(("127.0.0.1", port), timeout=2.0)
    sock.settimeout(0.05)

    def receive(size: int) -> bytes:
        try:
            return sock.recv(size)
        except TimeoutError:
            return b""

    return Wire(sock.sendall, receive), sock


@pytest.fixture
def arm() -> Iterator[ArmEmulator]:
    with make_arm() as emulator:
        yield emulator


@pytest.fixture
def server(arm: ArmEmulator) -> Iterator[KniServer]:
    with KniServer(arm) as kni_server:
        yield kni_server


@pytest.fixture
def wire(server: KniServer) -> Iterator[Wire]:
    client, sock = tcp_wire(server.port)
    with sock:
        yield client


def refusal(call: Callable[[], object]) -> ControllerError:
    with pytest.raises(ControllerError) as info:
        call()
    return info.value


# -- start-up and identification -------------------------------------------------------------


def test_start_up_sequence_answers_as_kni_reads_it(wire: Wire) -> None:
    for motor in range(1, 7):
        version = wire.command(b"V" + bytes([motor, 32]))
        assert version[1] == motor and tuple(version[3:8]) == kni.SLAVE_FIRMWARE
    assert wire.c(0, Flag.CLEAR_BUFFERS) == b"c\x01\x00"  # accepted, slave 0
    assert wire.command(b"B") == bytes([ord("b"), kni.MASTER_VERSION, kni.MASTER_REVISION])
    identification = wire.command(b"Y")
    assert identification[1:].rstrip(b"\0").decode() == kni.IDENTIFICATION
    assert wire.command(b"Z") == b"z"
    assert wire.command(b"X")[1:].rstrip(b"\0") == bytes(protocol.COMMANDS)
    error = refusal(lambda: wire.command(b"V" + bytes([7, 32])))
    assert error.code == kni.ERROR_BAD_ARGUMENT and "no motor 7" in error.text


def test_only_loopback_is_served(arm: ArmEmulator) -> None:
    with KniServer(arm) as server:
        assert server.host == "127.0.0.1"


# -- calibration -----------------------------------------------------------------------------


def test_encoders_are_invalid_and_targets_refused_before_calibration(wire: Wire) -> None:
    assert wire.statuses() == [MotorStatus.NOT_VALID] * 5 + [MotorStatus.HOLDING]
    assert wire.axis(1)[0] == MotorStatus.NOT_VALID
    error = refusal(lambda: wire.c(1, Flag.TARGET, 1000))
    assert (error.command, error.code, error.axis) == (ord("C"), kni.ERROR_NOT_CALIBRATED, 1)
    assert error.text == "not calibrated"


def test_calibration_leaves_every_joint_holding_at_its_encoder_offset(wire: Wire) -> None:
    wire.calibrate()
    assert wire.positions() == [*OFFSETS, kni.GRIPPER_HELD_COUNTS]
    assert wire.statuses() == [MotorStatus.HOLDING] * 6


def test_joints_report_calibrating_until_the_whole_run_is_over() -> None:
    with make_arm(speed=1.0) as arm, KniServer(arm) as server:
        client, sock = tcp_wire(server.port)
        with sock:
            client.calibrate()
            runs = [arm.motion_record(j) for j in range(1, 6)]
            # Emulated seconds at KNI's search speed: the shortest, joint 4 from 0 to its stop
            # at 26.5 deg, takes 1.8 s.
            assert min(run.duration for run in runs) > 1.5
            assert client.statuses()[:5] == [MotorStatus.CALIBRATING] * 5
            client.calibrate()  # a retried request changes nothing
            assert [arm.motion_record(j) for j in range(1, 6)] == runs
            time.sleep(0.1)
            assert client.axis(1)[0] == MotorStatus.CALIBRATING  # what KNI polls
            error = refusal(lambda: client.c(2, Flag.TARGET, 0))
            assert error.code == kni.ERROR_CALIBRATING
            client.c(0, Flag.FREEZE)  # stops the run: each joint brakes and holds...
            deadline = time.monotonic() + 2.0
            # ...short of its stop, so its position is still not referenced
            while client.statuses()[:5] != [MotorStatus.NOT_VALID] * 5:
                assert time.monotonic() < deadline
            assert all(arm.drives[j].mode == co.MODE_PROFILE_POSITION for j in range(1, 6))


# -- moves -----------------------------------------------------------------------------------


def test_target_moves_the_joint_and_the_true_tool_pose(arm: ArmEmulator, wire: Wire) -> None:
    wire.calibrate()
    before, _ = arm.true_tool_pose()
    assert wire.c(2, Flag.TARGET, -10000) == b"c\x01\x02"
    status, position, velocity = wire.axis(2)
    assert status == MotorStatus.HOLDING and abs(position + 10000) <= 2 and velocity == 0
    after, _ = arm.true_tool_pose()
    assert np.linalg.norm(after - before) > 10.0  # mm
    record = arm.motion_record(2)
    wire.c(2, Flag.TARGET, -10000)  # KNI re-sends a request whose reply it lost
    assert arm.motion_record(2) is record
    np.testing.assert_array_equal(arm.true_tool_pose()[0], after)


def test_speed_and_acceleration_become_the_drive_profile(arm: ArmEmulator, wire: Wire) -> None:
    wire.calibrate()
    assert wire.command(b"S" + bytes([3, 3, 100, 50, 0])) == b"s\x03\x03\x64\x32\x00"
    assert wire.command(b"S" + bytes([3, 4, 1, 0, 0]))[3] == 1
    assert wire.command(b"S" + bytes([3, 243, 0, 0, 0]))[3:] == bytes([100, 50, 0])
    wire.c(3, Flag.TARGET, 0)  # up from -31000: the positive direction's limit
    regs = arm.drives[3].regs
    assert regs.get(co.PROFILE_VELOCITY) == 100 * kni.VELOCITY_UNIT
    assert regs.get(co.PROFILE_ACCELERATION) == kni.ACCELERATION_UNIT
    assert regs.get(co.PROFILE_DECELERATION) == kni.ACCELERATION_UNIT
    wire.c(3, Flag.TARGET, -20000)
    assert regs.get(co.PROFILE_VELOCITY) == 50 * kni.VELOCITY_UNIT
    for bad in (b"S" + bytes([3, 3, 0, 50, 0]), b"S" + bytes([3, 4, 3, 0, 0])):
        error = refusal(partial(wire.command, bad))
        assert (error.code, error.axis) == (kni.ERROR_BAD_ARGUMENT, 3)


def test_target_outside_the_encoder_range_is_refused(arm: ArmEmulator, wire: Wire) -> None:
    wire.calibrate()
    error = refusal(lambda: wire.c(1, Flag.TARGET, 32000))
    low, high = SOFT_LIMITS_COUNTS[0]
    assert (error.command, error.code, error.axis) == (ord("C"), kni.ERROR_OUT_OF_RANGE, 1)
    assert f"{low}..{high}" in error.text
    assert wire.axis(1)[:2] == (MotorStatus.HOLDING, OFFSETS[0])


def test_freeze_stops_a_moving_joint_where_it_brakes() -> None:
    with make_arm(speed=1.0) as arm, KniServer(arm) as server:
        client, sock = tcp_wire(server.port)
        with sock:
            here = round(arm.drives[1].physical())
            client.c(1 + SET_ACTUAL, Flag.FREEZE, here)  # referenced, on, holding
            assert client.axis(1)[:2] == (MotorStatus.HOLDING, here)
            client.c(1, Flag.TARGET, -17000)  # about 2.2 s at the default profile
            time.sleep(0.3)
            status, _, velocity = client.axis(1)
            assert status == MotorStatus.MOVING and velocity < 0
            client.c(1, Flag.FREEZE)
            deadline = time.monotonic() + 2.0
            while client.axis(1)[0] != MotorStatus.HOLDING:
                assert time.monotonic() < deadline
            stopped = client.axis(1)[1]
            time.sleep(0.2)
            assert client.axis(1) == (MotorStatus.HOLDING, stopped, 0)
            assert -17000 + 10000 < stopped < here


def test_collision_holds_status_40_until_the_motor_is_off_and_on(
    arm: ArmEmulator, wire: Wire
) -> None:
    wire.calibrate()
    arm.force_following_error(1)
    wire.c(1, Flag.TARGET, 0)
    status, blocked, _ = wire.axis(1)
    assert status == MotorStatus.CRASHED and abs(blocked - OFFSETS[0] / 2) <= 2
    assert wire.statuses()[0] == MotorStatus.CRASHED
    error = refusal(lambda: wire.c(1, Flag.TARGET, 0))
    assert (error.code, error.axis) == (kni.ERROR_COLLISION, 1)
    wire.c(1, Flag.OFF)
    assert wire.axis(1)[:2] == (MotorStatus.OFF, blocked)
    wire.c(1, Flag.TARGET, 0)
    status, position, _ = wire.axis(1)
    assert status == MotorStatus.HOLDING and abs(position) <= 2


def test_without_collision_detection_a_blocked_joint_keeps_pressing(
    arm: ArmEmulator, wire: Wire
) -> None:
    wire.calibrate()
    assert wire.command(b"A\x00\x00") == b"a\x01"
    arm.force_following_error(4)
    wire.c(4, Flag.TARGET, 10000)
    status, position, _ = wire.axis(4)
    assert status == MotorStatus.MOVING and abs(position - (OFFSETS[3] + 10000) / 2) <= 2
    wire.c(4, Flag.FREEZE)  # what KNI's unBlock() sends
    assert wire.axis(4)[:2] == (MotorStatus.HOLDING, position)


# -- the wire --------------------------------------------------------------------------------


def test_unknown_and_unsupported_commands_are_refused(wire: Wire) -> None:
    wire.send(
        bytes([protocol.CONVENTION, protocol.ADDRESS, 1]) + b"Q" + crc16(b"Q").to_bytes(2, "big")
    )
    assert wire.read(3) == protocol.ERROR_FLAG_FRAME
    wire.send(protocol.ERROR_MESSAGE_REQUEST)
    error = protocol.parse_error_message(wire.read(protocol.ERROR_MESSAGE_SIZE))
    assert (error.command, error.code) == (ord("Q"), kni.ERROR_UNKNOWN_COMMAND)
    poly = refusal(lambda: wire.command(bytes([ord("G") + 128, 1, 0])))
    assert (poly.command, poly.code) == (ord("G") + 128, kni.ERROR_NOT_SUPPORTED)
    assert poly.text == "not supported by this emulator"
    with pytest.raises(ControllerError):
        wire.command(b"N\x02\x00")


def test_bad_crc_and_short_requests_go_unanswered_then_the_link_recovers(wire: Wire) -> None:
    good = protocol.request(b"B")
    wire.send(good[:-1] + bytes([good[-1] ^ 1]))
    assert wire.read(3, timeout=SILENCE_S) == b""
    wire.send(protocol.request(b"D\x01")[:-2])
    assert wire.read(3, timeout=SILENCE_S) == b""
    wire.send(b"\x17\x01\x01" + good)  # noise, then a request: found again
    assert protocol.parse_reply(ord("B"), wire.read(protocol.reply_size(ord("B"))))[0] == ord("b")
    wire.send(protocol.ERROR_MESSAGE_REQUEST)
    assert protocol.parse_error_message(wire.read(protocol.ERROR_MESSAGE_SIZE)).code == 0


def test_injected_link_faults_exercise_a_client_retry(server: KniServer, wire: Wire) -> None:
    server.faults.drop_requests(1)
    assert wire.frame(b"B", SILENCE_S) == b""  # nothing within the client's wait
    assert wire.command(b"B")[1] == kni.MASTER_VERSION
    server.faults.cut_replies(1)
    with pytest.raises(KniShortFrameError):
        protocol.parse_reply(ord("V"), wire.frame(b"V\x01\x20", SILENCE_S))
    server.faults.corrupt_replies(1)
    with pytest.raises(KniCrcError):
        protocol.parse_reply(ord("B"), wire.frame(b"B"))
    server.faults.delay_replies(0.2)
    start = time.monotonic()
    wire.command(b"Z")
    assert time.monotonic() - start >= 0.2


def test_serial_line_on_a_pty_serves_the_same_commands(arm: ArmEmulator) -> None:
    master, slave = open_pty()
    try:
        with KniSerialServer(arm, master):
            os.set_blocking(slave, False)

            def receive(size: int) -> bytes:
                time.sleep(0.005)
                try:
                    return os.read(slave, size)
                except BlockingIOError:
                    return b""

            def send(data: bytes) -> None:
                os.write(slave, data)

            line = Wire(send, receive)
            assert line.command(b"B")[1] == kni.MASTER_VERSION
            line.calibrate()
            line.c(5, Flag.TARGET, 0)
            status, position, _ = line.axis(5)
            assert status == MotorStatus.HOLDING and abs(position) <= 2
            assert refusal(lambda: line.command(b"D\x09")).code == kni.ERROR_BAD_ARGUMENT
    finally:
        os.close(slave)
        os.close(master)


def test_canopen_side_works_beside_kni_on_the_same_drives() -> None:
    channel = f"katanad-kni-{uuid.uuid4().hex}"
    settings = ArmSettings(heartbeat_ms=100, boot_timeout_s=3.0)
    bus = BusConfig(interface="virtual", channel=channel)
    with make_arm(channel=channel) as arm, KniServer(arm) as server:
        wire, sock = tcp_wire(server.port)
        with sock, KatanaArm(bus, SOFT_LIMITS_COUNTS, settings) as can_arm:  # opens it
            can_arm.enable()
            can_arm.home()
            reached = can_arm.move_to(np.array([20000, -20000, -20000, 20000, 20000])).counts
            assert wire.positions()[:5] == list(reached)
            assert wire.statuses()[:5] == [MotorStatus.HOLDING] * 5
            wire.c(1, Flag.TARGET, 0)
            assert abs(can_arm.read_positions().counts[0]) <= 2
