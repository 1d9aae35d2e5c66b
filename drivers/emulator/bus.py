"""The arm emulator's side of the python-can virtual bus, with the frame-level faults applied."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Sequence

import can
import canopen
from can.broadcastmanager import CyclicSendTaskABC
from can.interfaces.virtual import VirtualBus

from .faults import Faults


class EmulatorBus(VirtualBus):
    """The virtual bus, remembering its cyclic-send tasks (heartbeats) so that ``close()`` can
    join their threads instead of leaving them to die on their next wake-up."""

    def __init__(self, channel: str) -> None:
        super().__init__(channel=channel)
        self._cyclic: list[CyclicSendTaskABC] = []

    def _send_periodic_internal(
        self,
        msgs: can.Message | Sequence[can.Message],
        period: float,
        duration: float | None = None,
        autostart: bool = True,
        modifier_callback: Callable[[can.Message], None] | None = None,
    ) -> CyclicSendTaskABC:
        task = super()._send_periodic_internal(msgs, period, duration, autostart, modifier_callback)
        self._cyclic.append(task)
        return task

    def join_cyclic(self) -> None:
        for task in self._cyclic:
            task.stop()
            thread = getattr(task, "thread", None)
            if isinstance(thread, threading.Thread) and thread.is_alive():
                thread.join()


class EmulatorNetwork(canopen.Network):
    """The nodes' CANopen network: silenced nodes neither send nor hear what is addressed to
    them, dropped frames are not sent, delayed ones are sent late."""

    def __init__(self, bus: can.BusABC, faults: Faults) -> None:
        super().__init__(bus)
        self.NOTIFIER_CYCLE = 0.05
        self.faults = faults

    def send_message(self, can_id: int, data: bytes, remote: bool = False) -> None:
        if (can_id & 0x7F) in self.faults.silenced or self.faults.take_drop(can_id):
            return
        if self.faults.delay_s:
            time.sleep(self.faults.delay_s)
        super().send_message(can_id, data, remote)

    def notify(self, can_id: int, data: bytearray, timestamp: float) -> None:
        addressed = can_id & 0x7F if can_id & 0x780 in (0x200, 0x600) else None
        if addressed in self.faults.silenced:
            return
        super().notify(can_id, data, timestamp)
