"""The socketcand bridge speaks exactly what python-can's socketcand client expects."""

from __future__ import annotations

import socket
import threading
import uuid
from collections.abc import Iterator

import can
import pytest
from can.interfaces.socketcand.socketcand import (
    convert_ascii_message_to_can_message,
    convert_can_message_to_ascii_message,
)

from katanad.drivers.emulator.socketcand import SocketcandServer, format_frame, parse_send


@pytest.mark.parametrize(
    "msg",
    [
        can.Message(arbitration_id=0x601, data=bytes([0x40, 0x64, 0x60, 0, 0, 0, 0, 0])),
        can.Message(arbitration_id=0x080, data=b""),  # SYNC: no data bytes
        can.Message(arbitration_id=0x1ABCDE, is_extended_id=True, data=b"\x01\xff"),
    ],
)
def test_frames_round_trip_through_the_python_can_codec(msg: can.Message) -> None:
    msg.timestamp = 1765520000.123456
    parsed = convert_ascii_message_to_can_message(format_frame(msg))
    assert (parsed.arbitration_id, parsed.is_extended_id, bytes(parsed.data)) == (
        msg.arbitration_id,
        msg.is_extended_id,
        bytes(msg.data),
    )
    assert parsed.timestamp == pytest.approx(msg.timestamp)
    sent = parse_send(convert_can_message_to_ascii_message(msg)[1:-1])
    assert sent is not None
    assert (sent.arbitration_id, sent.is_extended_id, bytes(sent.data)) == (
        msg.arbitration_id,
        msg.is_extended_id,
        bytes(msg.data),
    )


@pytest.fixture
def server() -> Iterator[SocketcandServer]:
    with SocketcandServer(f"katanad-test-{uuid.uuid4().hex}") as srv:
        yield srv


def test_handshake_is_exactly_what_the_client_expects(server: SocketcandServer) -> None:
    with socket.create_connection(("127.0.0.1", server.port), timeout=2) as raw:
        assert raw.recv(256) == b"< hi >"
        raw.sendall(b"< open can0 >")
        assert raw.recv(256) == b"< ok >"
        raw.sendall(b"< rawmode >")
        assert raw.recv(256) == b"< ok >"


def test_unknown_bus_is_refused(server: SocketcandServer) -> None:
    with socket.create_connection(("127.0.0.1", server.port), timeout=2) as raw:
        assert raw.recv(256) == b"< hi >"
        raw.sendall(b"< open vcan7 >")
        assert raw.recv(256).startswith(b"< error")


def test_clients_and_the_virtual_channel_share_one_bus(server: SocketcandServer) -> None:
    before = set(threading.enumerate())
    options = {"interface": "socketcand", "channel": "can0", "host": "127.0.0.1"}
    with (
        can.Bus(**options, port=server.port) as a,
        can.Bus(**options, port=server.port) as b,
        can.Bus(interface="virtual", channel=server.channel) as local,
    ):
        a.send(can.Message(arbitration_id=0x123, data=b"\x01\x02"))
        for bus in (b, local):
            got = bus.recv(2.0)
            assert got is not None
            assert (got.arbitration_id, bytes(got.data)) == (0x123, b"\x01\x02")
        local.send(can.Message(arbitration_id=0x7FF, data=b""))
        for bus in (a, b):
            got = bus.recv(2.0)
            assert got is not None
            assert (got.arbitration_id, bytes(got.data)) == (0x7FF, b"")
    server.close()
    assert set(threading.enumerate()) <= before
