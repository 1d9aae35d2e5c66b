"""A plain canopen master for tests that look at the nodes from outside katanad's driver."""

from __future__ import annotations

import canopen

#: canopen's notifier waits up to this long for a frame before it sees it is stopped: its
#: default, 1 s, is what every ``disconnect()`` would cost (the driver and the emulator set the
#: same).
NOTIFIER_CYCLE_S = 0.05


def plain_network() -> canopen.Network:
    """A ``canopen.Network`` to connect, add nodes to, and ``disconnect()`` in ``finally``."""
    network = canopen.Network()
    network.NOTIFIER_CYCLE = NOTIFIER_CYCLE_S
    return network
