"""Timing and table helpers shared by the benchmark groups of ``tools/bench.py``.

A figure is the median of ``repeat`` runs after one warm-up, with its spread (min..max). Cases
that are compared with each other are measured interleaved (A B C A B C ...), so a noisy spell of
the machine hits all of them alike and their ratio stays meaningful.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field


@dataclass(frozen=True)
class Timing:
    """Wall times in seconds of the repeated runs of one case."""

    times_s: tuple[float, ...]

    @property
    def median(self) -> float:
        return statistics.median(self.times_s)

    @property
    def low(self) -> float:
        return min(self.times_s)

    @property
    def high(self) -> float:
        return max(self.times_s)

    def ms(self) -> str:
        """``median`` in ms."""
        return fmt_ms(self.median)

    def spread(self) -> str:
        """``min..max`` in ms."""
        return f"{fmt_ms(self.low)}..{fmt_ms(self.high)}"

    def per(self, count: int, unit: str = "us") -> str:
        """The median divided by ``count`` (time per item) in ``unit`` (us or ms)."""
        scale = 1e6 if unit == "us" else 1e3
        return _significant(self.median / count * scale)


def _significant(value: float) -> str:
    if value >= 100:
        return f"{value:.0f}"
    if value >= 10:
        return f"{value:.1f}"
    if value >= 1:
        return f"{value:.2f}"
    return f"{value:.3f}"


def fmt_ms(seconds: float) -> str:
    return _significant(seconds * 1e3)


def ratio(slow: Timing, fast: Timing) -> str:
    """How many times ``fast`` is faster than ``slow`` (ratio of the medians)."""
    return f"{slow.median / fast.median:.1f}x"


def measure(fn: Callable[[], object], repeat: int, warmup: bool = True) -> Timing:
    """Wall time of ``repeat`` calls of ``fn`` (one untimed call first unless ``warmup`` is False)."""
    return measure_interleaved({"": fn}, repeat, warmup)[""]


def measure_interleaved(
    cases: Mapping[str, Callable[[], object]], repeat: int, warmup: bool = True
) -> dict[str, Timing]:
    """Each case ``repeat`` times, round-robin, so all of them see the same machine noise."""
    if warmup:
        for fn in cases.values():
            fn()
    times: dict[str, list[float]] = {name: [] for name in cases}
    for _ in range(repeat):
        for name, fn in cases.items():
            start = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - start)
    return {name: Timing(tuple(t)) for name, t in times.items()}


@dataclass
class Table:
    """One result table: printed as aligned text and written as Markdown."""

    title: str
    header: list[str]
    rows: list[list[str]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    def add(self, *cells: object) -> None:
        self.rows.append([str(c) for c in cells])

    def text(self) -> str:
        widths = [
            max(len(r[i]) for r in [self.header, *self.rows]) for i in range(len(self.header))
        ]
        lines = [self.title, "-" * len(self.title)]
        for row in [self.header, *self.rows]:
            cells = [row[0].ljust(widths[0])] + [
                c.rjust(w) for c, w in zip(row[1:], widths[1:], strict=True)
            ]
            lines.append("  ".join(cells))
        lines += [f"  * {n}" for n in self.notes]
        return "\n".join(lines)

    def markdown(self) -> str:
        def cell(text: str) -> str:
            text = text.replace("|", "\\|")
            return f"↳ {text.lstrip()}" if text.startswith("  ") else text  # Markdown eats indents

        def line(cells: list[str]) -> str:
            return "| " + " | ".join(cell(c) for c in cells) + " |"

        lines = [f"### {self.title}", "", line(self.header)]
        lines.append("|---|" + "---:|" * (len(self.header) - 1))
        lines += [line(row) for row in self.rows]
        if self.notes:
            lines.append("")
            lines += [f"- {n}" for n in self.notes]
        return "\n".join(lines)
