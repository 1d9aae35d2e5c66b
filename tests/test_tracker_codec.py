"""NDI Combined API and raw-marker codecs, byte for byte against protocols/tracker/README.md."""

from __future__ import annotations

import contextlib
import math
import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from katanad.drivers.tracker.errors import (
    CrcError,
    NdiReplyError,
    TrackerProtocolError,
    TruncatedFrameError,
)
from katanad.drivers.tracker.markers import MarkerFrame, decode_marker_line, encode_marker_line
from katanad.drivers.tracker.ndi import (
    BX_NOT_NORMALLY_REPORTED,
    BX_TRANSFORMS,
    HANDLE_DISABLED,
    HANDLE_MISSING,
    HANDLE_VALID,
    BxHandle,
    BxReply,
    PortHandle,
    bx_body_length,
    crc16,
    decode_bx,
    decode_command,
    decode_phsr,
    decode_reply,
    encode_bx,
    encode_command,
    encode_error,
    encode_phsr,
    encode_reply,
    parse_bx_options,
)

README = (Path(__file__).parents[1] / "protocols" / "tracker" / "README.md").read_text()

S = math.sqrt(0.5)
VALID = BxReply(
    (BxHandle(1, HANDLE_VALID, (S, S, 0.0, 0.0), (384.0, -145.0, 348.8), 0.0078125, 0x31, 42),),
    0,
)
VALID_HEX = (
    "C4 A5 2D 00 30 43 01 01 01 F3 04 35 3F F3 04 35 3F 00 00 00 00 00 00 00 00 00 00 C0 43 "
    "00 00 11 C3 66 66 AE 43 00 00 00 3C 31 00 00 00 2A 00 00 00 00 00 84 CC"
)
MISSING = BxReply((BxHandle(1, HANDLE_MISSING, port_status=0x31, frame=43),), 0)
MISSING_HEX = "C4 A5 0D 00 29 83 01 01 02 31 00 00 00 2B 00 00 00 00 00 A3 DB"
DISABLED = BxReply((BxHandle(1, HANDLE_DISABLED),), 0)
DISABLED_HEX = "C4 A5 05 00 2E 43 01 01 04 00 00 7D FD"
OPTIONS = BX_TRANSFORMS | BX_NOT_NORMALLY_REPORTED


def frame_bytes(hex_text: str) -> bytes:
    return bytes.fromhex(hex_text.replace(" ", ""))


def readme_frame(number: int) -> bytes:
    """The bytes of the README's worked BX frame: leading hex pairs of each line of its block."""
    block = README.split(f"**Worked frame {number}**")[1].split("```")[1]
    pairs: list[str] = []
    for line in block.splitlines():
        for token in line.split():
            if not re.fullmatch(r"[0-9A-F]{2}", token):
                break
            pairs.append(token)
    return bytes.fromhex("".join(pairs))


def test_crc16_check_values() -> None:
    assert crc16(b"123456789") == 0xBB3D
    assert crc16(b"OKAY") == 0xA896
    assert crc16(b"") == 0


@pytest.mark.parametrize(
    ("name", "params", "wire"),
    [
        ("INIT", "", b"INIT:E3A5\r"),
        ("PHSR", "00", b"PHSR:0020FF\r"),
        ("PHSR", "02", b"PHSR:02E17E\r"),
        ("PINIT", "01", b"PINIT:0131EA\r"),
        ("PENA", "01D", b"PENA:01D6D3B\r"),
        ("TSTART", "", b"TSTART:5423\r"),
        ("BX", "0801", b"BX:080100EC\r"),
        ("BX", "0001", b"BX:0001C26D\r"),
        ("TSTOP", "", b"TSTOP:2C14\r"),
    ],
)
def test_commands_match_the_documented_bytes(name: str, params: str, wire: bytes) -> None:
    assert encode_command(name, params) == wire
    assert wire.decode().replace("\r", "\\r") in README
    parsed = decode_command(wire[:-1])
    assert (parsed.name, parsed.params, parsed.with_crc) == (name, params, True)


def test_command_without_crc_and_with_a_bad_crc() -> None:
    parsed = decode_command(b"bx 0801")
    assert (parsed.name, parsed.params, parsed.with_crc) == ("BX", "0801", False)
    with pytest.raises(CrcError, match="command CRC"):
        decode_command(b"INIT:E3A6")
    with pytest.raises(TruncatedFrameError):
        decode_command(b"IN:")


@pytest.mark.parametrize(
    ("payload", "wire"),
    [
        ("OKAY", b"OKAYA896\r"),
        ("0101001", b"010100101AF\r"),
        ("0101031", b"0101031F1AF\r"),
        ("00", b"001414\r"),
    ],
)
def test_ascii_replies_match_the_documented_bytes(payload: str, wire: bytes) -> None:
    assert encode_reply(payload) == wire
    assert wire.decode()[:-1] in README
    assert decode_reply(wire, "X") == payload


def test_error_reply_is_a_typed_error_with_its_code() -> None:
    assert encode_error(0x0C) == b"ERROR0C4E42\r"
    assert encode_error(0x04) == b"ERROR046802\r"
    with pytest.raises(NdiReplyError, match=r"BX:0801.*ERROR0C.*current mode") as caught:
        decode_reply(b"ERROR0C4E42\r", "BX:0801")
    assert caught.value.code == 0x0C


@pytest.mark.parametrize(
    "wire",
    [b"OKAYA897\r", b"OKAYA896", b"OK\r", b"OKAYZZZZ\r", b"OK\xffYA896\r", b"ERRORXX2A5B\r"],
)
def test_corrupted_ascii_replies_are_errors(wire: bytes) -> None:
    with pytest.raises(TrackerProtocolError):
        decode_reply(wire, "INIT:")


def test_corrupted_crc_is_a_crc_error_not_a_value() -> None:
    with pytest.raises(CrcError, match="expected A896"):
        decode_reply(b"OKAYA897\r", "INIT:")


def test_phsr_layout() -> None:
    handles = [PortHandle(0x01, 0x031), PortHandle(0x0A, 0x001)]
    assert encode_phsr(handles) == "0201031" + "0A001"
    assert decode_phsr("0201031" + "0A001") == handles
    assert decode_phsr("00") == []
    for bad in ("", "0", "010103", "01010311", "01G1031"):
        with pytest.raises(TrackerProtocolError):
            decode_phsr(bad)


@pytest.mark.parametrize(
    ("number", "reply", "hex_text", "options"),
    [
        (1, VALID, VALID_HEX, OPTIONS),
        (2, MISSING, MISSING_HEX, 0x0001),
        (3, DISABLED, DISABLED_HEX, 0x0001),
    ],
)
def test_bx_frames_match_the_documented_bytes(
    number: int, reply: BxReply, hex_text: str, options: int
) -> None:
    wire = frame_bytes(hex_text)
    assert readme_frame(number) == wire
    assert encode_bx(reply, options) == wire
    decoded = decode_bx(wire, options)
    assert decoded.system_status == 0
    (entry,) = decoded.handles
    (expected,) = reply.handles
    assert (entry.handle, entry.status, entry.port_status, entry.frame) == (
        expected.handle,
        expected.status,
        expected.port_status,
        expected.frame,
    )
    if expected.quaternion is not None:
        assert entry.quaternion == pytest.approx(expected.quaternion, abs=1e-7)
        assert entry.translation == pytest.approx(expected.translation, abs=1e-4)
        assert entry.rms == 0.0078125
    else:
        assert entry.quaternion is None and entry.translation is None and entry.rms is None


def test_bx_header_fields() -> None:
    wire = frame_bytes(VALID_HEX)
    assert bx_body_length(wire[:6]) == 45 == len(wire) - 8


def test_bx_without_transform_option_is_handle_and_status_only() -> None:
    wire = encode_bx(VALID, 0x0800)
    assert wire[6:-2] == bytes([1, 1, HANDLE_VALID, 0, 0])
    assert decode_bx(wire, 0x0800).handles == (BxHandle(1, HANDLE_VALID),)


def test_bx_options_parse() -> None:
    assert parse_bx_options("0801") == 0x0801
    assert parse_bx_options("") == BX_TRANSFORMS
    for bad in ("801", "08010", "0x01", "GGGG"):
        with pytest.raises(TrackerProtocolError):
            parse_bx_options(bad)


def corrupt(wire: bytes, index: int) -> bytes:
    return wire[:index] + bytes([wire[index] ^ 0x01]) + wire[index + 1 :]


@pytest.mark.parametrize(
    ("index", "error", "message"),
    [
        (0, TrackerProtocolError, "C4 A5"),
        (2, CrcError, "header CRC"),
        (4, CrcError, "header CRC"),
        (20, CrcError, "body CRC"),
        (51, CrcError, "body CRC"),
    ],
)
def test_corrupted_bx_frames(index: int, error: type[Exception], message: str) -> None:
    with pytest.raises(error, match=message):
        decode_bx(corrupt(frame_bytes(VALID_HEX), index), OPTIONS)


@pytest.mark.parametrize("length", [0, 3, 5, 6, 30, 52])
def test_truncated_bx_frames(length: int) -> None:
    with pytest.raises(TruncatedFrameError):
        decode_bx(frame_bytes(VALID_HEX)[:length], OPTIONS)


def test_bx_body_shorter_than_its_handles_and_trailing_bytes() -> None:
    short = BxReply((BxHandle(1, HANDLE_VALID, (1, 0, 0, 0), (0, 0, 0), 0, 0x31, 1),), 0)
    # Encoded without the transform block, decoded as if it had one: the body runs short.
    with pytest.raises(TruncatedFrameError, match="BX body ends"):
        decode_bx(encode_bx(short, 0x0000), BX_TRANSFORMS)
    with pytest.raises(TrackerProtocolError, match="after its CRC"):
        decode_bx(frame_bytes(DISABLED_HEX) + b"\x00", 1)


def test_bx_unknown_handle_status_is_rejected() -> None:
    wire = encode_bx(BxReply((BxHandle(1, 0x08),), 0), 0x0001)
    with pytest.raises(TrackerProtocolError, match="unknown status"):
        decode_bx(wire, 0x0001)


@settings(max_examples=300, deadline=None)
@given(index=st.integers(0, 52), flip=st.integers(1, 255))
def test_any_single_byte_change_is_detected(index: int, flip: int) -> None:
    wire = bytearray(frame_bytes(VALID_HEX))
    wire[index] ^= flip
    with pytest.raises(TrackerProtocolError):
        decode_bx(bytes(wire), OPTIONS)


@settings(max_examples=300, deadline=None)
@given(data=st.binary(max_size=80), options=st.integers(0, 0xFFFF))
def test_arbitrary_bytes_decode_or_raise_a_typed_error(data: bytes, options: int) -> None:
    for wire in (data, frame_bytes(VALID_HEX)[:6] + data):
        with contextlib.suppress(TrackerProtocolError):
            decode_bx(wire, options)
    for line in (data, b"PHSR:" + data):
        with contextlib.suppress(TrackerProtocolError):
            decode_command(line)
        with contextlib.suppress(TrackerProtocolError, NdiReplyError):
            decode_reply(line + b"\r", "X")


def test_marker_line_round_trip_with_occlusion() -> None:
    markers = np.array([[384.0, -145.0, 378.8], [358.019238, -145.0, 333.8], [np.nan] * 3])
    line = encode_marker_line(MarkerFrame(42, 1765520000.125, markers))
    assert line.decode().strip() in README
    decoded = decode_marker_line(line, 3)
    assert decoded.frame == 42 and decoded.timestamp == 1765520000.125
    np.testing.assert_array_equal(decoded.markers, markers)


@pytest.mark.parametrize(
    ("line", "message"),
    [
        (b"not json\n", "not JSON"),
        (b"[1, 2]\n", "not a JSON object"),
        (b'{"timestamp": 1.0, "markers": [null, null, null]}\n', "frame"),
        (b'{"frame": true, "timestamp": 1.0, "markers": [null, null, null]}\n', "frame"),
        (b'{"frame": 1, "timestamp": "x", "markers": [null, null, null]}\n', "timestamp"),
        (b'{"frame": 1, "timestamp": 1.0, "markers": [null, null]}\n', "3 markers"),
        (b'{"frame": 1, "timestamp": 1.0, "markers": [[1, 2], null, null]}\n', "marker 0"),
        (b'{"frame": 1, "timestamp": 1.0, "markers": [null, [1, 2, "a"], null]}\n', "marker 1"),
        (b'{"frame": 1, "timestamp": 1.0, "markers": [null, null, [1, 2, NaN]]}\n', "marker 2"),
    ],
)
def test_bad_marker_lines_are_named(line: bytes, message: str) -> None:
    with pytest.raises(TrackerProtocolError, match=message):
        decode_marker_line(line, 3)
