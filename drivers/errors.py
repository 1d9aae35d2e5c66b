"""The drivers' own error tree, so the drivers need nothing from the application above them.

Two kinds, as a caller must tell them apart: a fault of a device or its link (the bus, a node,
the tracker, its socket), and a request the driver refused before it touched the hardware (a
target outside the limits, a malformed argument, an unreadable emulator state file). The
application maps them onto its own outcomes (katanad's CLI: exit 1 and exit 2).
"""

from __future__ import annotations


class DriverError(Exception):
    """Base of every error a driver or emulator raises on purpose, with a message for a user."""


class DeviceError(DriverError):
    """A device, or the link to it, failed during work."""


class DriverInputError(DriverError):
    """A request refused before anything was sent: the message says what was wrong with it."""
