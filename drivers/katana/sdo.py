"""The SDO client the driver's nodes use: canopen's, with the late answer of a retried request
thrown away instead of being taken for the next request's.

canopen's client sends a request again when its answer is late (``MAX_RETRIES``). When the first
answer then arrives after all, the client takes it, and the retry's answer waits in the queue;
if it arrives after the *next* request was sent, it is taken for that one's, and canopen fails
the read ("Node returned a value for 0x2100:01 instead, maybe there is another SDO client
communicating on the same SDO channel?"). That is seen on a loaded machine, and on a busy bus
with a node slow to answer. CiA 301 gives one transfer at a time per SDO channel, and the
initiating answer of an upload or download (and an abort) names the object it answers: one that
names another object is such a late duplicate, and is dropped here. Segments carry no object
and are passed through as canopen has them.
"""

from __future__ import annotations

import logging
from typing import Any

import canopen
from canopen.sdo.client import SdoClient
from canopen.sdo.constants import (
    REQUEST_DOWNLOAD,
    REQUEST_UPLOAD,
    RESPONSE_ABORTED,
    RESPONSE_DOWNLOAD,
    RESPONSE_UPLOAD,
)

log = logging.getLogger(__name__)

#: Answers read past before one names the object asked for: more than the client's retries
#: could ever leave queued.
MAX_STALE = 8


class MatchingSdoClient(SdoClient):
    """An SDO client whose initiating requests take only the answer naming their object."""

    def request_response(self, sdo_request: bytes | bytearray) -> bytes:
        command = sdo_request[0] & 0xE0
        if command not in (REQUEST_UPLOAD, REQUEST_DOWNLOAD):
            answer: bytes = super().request_response(sdo_request)  # type: ignore[no-untyped-call]
            return answer
        wanted = bytes(sdo_request[1:4])  # index (2 bytes, little-endian) and subindex
        answer = super().request_response(sdo_request)  # type: ignore[no-untyped-call]
        for _ in range(MAX_STALE):
            if _answers(answer, wanted):
                return answer
            log.info(
                "node 0x%X: dropped a late SDO answer for 0x%04X:%02X",
                self.rx_cobid - 0x600,
                int.from_bytes(answer[1:3], "little"),
                answer[3],
            )
            answer = self.read_response()  # type: ignore[no-untyped-call]
        return answer  # canopen names the mismatch


def _answers(answer: bytes, wanted: bytes) -> bool:
    """Whether ``answer`` is an initiating answer (or an abort) naming the object ``wanted``;
    an answer of another kind is not ours to judge (canopen reports it)."""
    kind = answer[0] & 0xE0
    if kind not in (RESPONSE_UPLOAD, RESPONSE_DOWNLOAD, RESPONSE_ABORTED):
        return True
    return bytes(answer[1:4]) == wanted


class KatanaNode(canopen.RemoteNode):
    """A remote node whose SDO channels are ``MatchingSdoClient``s."""

    def add_sdo(self, rx_cobid: int, tx_cobid: int) -> Any:
        client = MatchingSdoClient(rx_cobid, tx_cobid, self.object_dictionary)  # type: ignore[no-untyped-call]
        self.sdo_channels.append(client)
        if self.has_network():
            self.network.subscribe(client.tx_cobid, client.on_response)
        return client
