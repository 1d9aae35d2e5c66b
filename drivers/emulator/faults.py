"""The arm emulator's fault switches, set by tests and read where each fault takes effect."""

from __future__ import annotations


class Faults:
    """Test-time fault injection; every switch is read on the notifier thread.

    ``silenced`` nodes neither send nor hear; ``drops`` counts the frames still to lose per COB-ID;
    every frame sent waits ``delay_s``; ``refused_writes`` are (node, index) SDO downloads that
    abort; a joint in ``collisions`` is blocked halfway through its next move.
    """

    def __init__(self) -> None:
        self.silenced: set[int] = set()
        self.drops: dict[int, int] = {}
        self.delay_s = 0.0
        self.refused_writes: set[tuple[int, int]] = set()
        self.collisions: set[int] = set()

    def take_drop(self, cob_id: int) -> bool:
        """Whether to lose this frame with ``cob_id`` (using up one of its drops)."""
        left = self.drops.get(cob_id, 0)
        if left:
            self.drops[cob_id] = left - 1
        return left > 0
