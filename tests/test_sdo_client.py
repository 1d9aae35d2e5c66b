"""The driver's SDO client (drivers/katana/sdo.py) against a node written here that answers
one request twice, the second time late: as a node slow to answer a retried request does, or a
loaded machine's emulator. canopen's own client then takes the late answer for the next
request's and fails the read; the driver's drops it."""

from __future__ import annotations

import itertools
import struct
import threading
from collections.abc import Iterator

import can
import canopen
import pytest
from canopen.sdo.exceptions import SdoAbortedError, SdoCommunicationError
from plain_canopen import plain_network

from katanad.drivers.katana.sdo import KatanaNode

NODE = 3
_channels = itertools.count()


class SlowNode:
    """Answers expedited uploads of 0x2100:sub with ``1000 + sub`` (UNSIGNED32). The answer to
    the first request is sent once more just before the second request's answer; 0x2100:09 is
    answered with an abort."""

    def __init__(self, channel: str) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
        self.stop = threading.Event()
        self.late: bytes | None = None
        self.thread = threading.Thread(target=self.run, daemon=True)
        self.thread.start()

    def run(self) -> None:
        first = True
        while not self.stop.is_set():
            message = self.bus.recv(0.05)
            if message is None or message.arbitration_id != 0x600 + NODE:
                continue
            command, index, sub = struct.unpack_from("<BHB", message.data)
            if command != 0x40:
                continue
            if sub == 9:
                answer = struct.pack("<BHBI", 0x80, index, sub, 0x06020000)
            else:
                answer = struct.pack("<BHBI", 0x43, index, sub, 1000 + sub)
            if self.late is not None:
                self._send(self.late)
                self.late = None
            self._send(answer)
            if first:
                self.late, first = answer, False

    def _send(self, data: bytes) -> None:
        self.bus.send(can.Message(arbitration_id=0x580 + NODE, data=data, is_extended_id=False))

    def close(self) -> None:
        self.stop.set()
        self.thread.join()
        self.bus.shutdown()


@pytest.fixture
def channel() -> Iterator[str]:
    name = f"sdo-test-{next(_channels)}-{threading.get_ident()}"
    node = SlowNode(name)
    try:
        yield name
    finally:
        node.close()


def _read(node: canopen.RemoteNode, channel: str, subs: list[int]) -> list[int]:
    network = plain_network()
    network.add_node(node)
    network.connect(interface="virtual", channel=channel)
    try:
        return [int.from_bytes(node.sdo.upload(0x2100, sub), "little") for sub in subs]
    finally:
        network.disconnect()


def test_canopen_s_own_client_takes_a_late_answer_for_the_next_request_s(channel: str) -> None:
    with pytest.raises(SdoCommunicationError, match="Node returned a value for 0x2100:01"):
        _read(canopen.RemoteNode(NODE, canopen.ObjectDictionary()), channel, [1, 2, 3])


def test_the_driver_s_client_drops_the_late_answer_and_reads_each_object(channel: str) -> None:
    node = KatanaNode(NODE, canopen.ObjectDictionary())
    assert _read(node, channel, [1, 2, 3]) == [1001, 1002, 1003]


def test_an_abort_naming_the_object_still_fails_the_read(channel: str) -> None:
    node = KatanaNode(NODE, canopen.ObjectDictionary())
    with pytest.raises(SdoAbortedError):
        _read(node, channel, [1, 9])
