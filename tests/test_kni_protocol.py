"""The KNI wire protocol, byte for byte against the protocol's facts (issue 12): check values,
framing of every command, the error flag and its message, and garbage refused as typed errors."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from katanad.drivers.checksums import crc16
from katanad.drivers.kni import protocol as kni
from katanad.drivers.kni.errors import (
    KniCommandError,
    KniCrcError,
    KniProtocolError,
    KniShortFrameError,
)


def test_the_crc_is_crc16_arc_with_the_documented_check_values() -> None:
    assert crc16(b"123456789") == 0xBB3D
    assert crc16(b"B") == 0x3180
    assert crc16(b"") == 0


def test_the_firmware_version_request_is_the_documented_six_bytes() -> None:
    assert kni.request(b"B") == bytes.fromhex("01 18 01 42 31 80")


@pytest.mark.parametrize("command", sorted(kni.COMMANDS), ids=lambda c: f"{c:02X}")
def test_every_command_frames_and_parses_back(command: int) -> None:
    size = kni.COMMANDS[command]
    packet = bytes([command]) + bytes(range(1, size.send))
    frame = kni.request(packet)
    assert len(frame) == 3 + size.send + 2 == kni.request_size(frame[:3])
    assert frame[:3] == bytes([1, 24, size.send])
    assert kni.parse_request(frame) == packet
    data = bytes([kni.reply_letter(command)]) + bytes(size.read - 1)
    answer = kni.reply(data)
    assert len(answer) == kni.reply_size(command)
    assert kni.parse_reply(command, answer) == data


def test_the_documented_sizes() -> None:
    table = {chr(c) if c < 128 else "G+128": (s.send, s.read) for c, s in kni.COMMANDS.items()}
    assert table == {
        "B": (1, 3), "X": (1, 181), "Y": (1, 84), "Z": (1, 1), "C": (5, 3), "D": (2, 8),
        "E": (2, 18), "V": (3, 13), "N": (3, 13), "G": (14, 2), "G+128": (3, 2), "H": (75, 3),
        "A": (3, 2), "S": (6, 6), "I": (2, 3), "M": (5, 4), "T": (5, 2),
    }  # fmt: skip


def test_a_packet_of_the_wrong_size_or_an_unknown_command_is_never_sent() -> None:
    with pytest.raises(KniCommandError, match="a packet of 5 bytes, got 3"):
        kni.request(b"C\x01\x18")
    with pytest.raises(KniCommandError, match="no KNI command 0x51"):
        kni.request(b"Q")
    with pytest.raises(KniCommandError, match="signed 16-bit"):
        kni.s16(40000)


def test_a_damaged_reply_is_refused_not_used() -> None:
    good = kni.reply(b"d" + bytes([8]) + kni.s16(-1234) + bytes(4))
    assert kni.read_s16(kni.parse_reply(ord("D"), good), 2) == -1234
    flipped = bytes([good[0], good[1] ^ 0x10, *good[2:]])
    with pytest.raises(KniCrcError):
        kni.parse_reply(ord("D"), flipped)
    with pytest.raises(KniShortFrameError, match="10 bytes expected, got 9"):
        kni.parse_reply(ord("D"), good[:-1])
    with pytest.raises(KniProtocolError, match="starts with 0x65"):
        kni.parse_reply(ord("D"), kni.reply(b"e" + bytes(7)))


def test_the_error_flag_and_its_message_round_trip() -> None:
    assert bytes([0xC0]) + crc16(b"\xc0").to_bytes(2, "big") == kni.ERROR_FLAG_FRAME
    with pytest.raises(kni.ControllerFlagged):
        kni.parse_reply(ord("C"), kni.ERROR_FLAG_FRAME)
    assert bytes.fromhex("00 00 00 c1") == kni.ERROR_MESSAGE_REQUEST
    message = kni.error_message(ord("C"), -3, 4, "target position out of range")
    assert len(message) == 57 and message[0] == 0xC1
    error = kni.parse_error_message(message)
    assert (error.command, error.code, error.axis) == (ord("C"), -3, 4)
    assert str(error) == "motor 4: controller refused 'C': target position out of range (code -3)"
    with pytest.raises(KniCrcError):
        kni.parse_error_message(message[:-1] + bytes([message[-1] ^ 1]))


@given(st.binary(max_size=90))
def test_any_bytes_are_a_request_or_a_typed_refusal(frame: bytes) -> None:
    try:
        packet = kni.parse_request(frame)
    except (KniProtocolError, KniCommandError):
        return
    assert kni.request(packet) == frame


@given(st.sampled_from(sorted(kni.COMMANDS)), st.binary(max_size=190))
def test_any_bytes_are_a_reply_or_a_typed_refusal(command: int, frame: bytes) -> None:
    try:
        data = kni.parse_reply(command, frame)
    except (KniProtocolError, kni.ControllerFlagged):
        return
    assert kni.reply(data) == frame
