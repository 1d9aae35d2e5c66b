"""CRC-16/ARC: polynomial 0x8005 reflected (0xA001), initial value 0, no final xor.

Both the NDI Combined API and the Katana controller's KNI protocol check their frames with it:
``crc16(b"123456789") == 0xBB3D``. One table look-up per byte: every tracker frame and every
controller reply is checked, on the per-pose path.
"""

from __future__ import annotations


def _table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = (crc >> 1) ^ 0xA001 if crc & 1 else crc >> 1
        table.append(crc)
    return tuple(table)


_TABLE = _table()


def crc16(data: bytes) -> int:
    """The CRC-16/ARC of ``data``."""
    crc = 0
    for byte in data:
        crc = (crc >> 8) ^ _TABLE[(crc ^ byte) & 0xFF]
    return crc
