"""Figures as SVG, drawn by katanad itself: axes with linear or logarithmic scales, points,
lines, bars, arrows, circles and legends.

Why not matplotlib: a campaign's two plots cost 1.5 s of CPU in matplotlib (0.7 s of it the
import), a third of a short campaign, and matplotlib with its font, image and contour
libraries was most of what ``make demo`` installed. katanad's figures are a few kinds of
scatter and bar plots, which SVG says directly; the files are a few tens of kB, stay sharp at
any zoom, open in any browser and render beside ``report.md`` in Markdown viewers.

Each series is one ``<g class="series" data-label="...">`` holding one element per point, so
a figure can be read back (the tests do) as well as looked at.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from xml.sax.saxutils import escape, quoteattr

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]
_Scale = Callable[[float], float]  # data to pixels along one axis

FONT = "DejaVu Sans, Helvetica, Arial, sans-serif"
#: A character's width as a share of the font size, for laying out legends (SVG cannot
#: measure text before it is drawn; this is the mean width of DejaVu Sans' characters).
CHAR_WIDTH = 0.6


@dataclass(frozen=True)
class Style:
    """How a series is drawn. ``marker``: "." a dot, "o" a ring, "+" and "x" crosses, "_" a
    dash, None none; ``line``: join the points."""

    color: str = "#4c72b0"
    marker: str | None = "."
    line: bool = False
    size: float = 2.5
    opacity: float = 1.0


def nice_ticks(low: float, high: float, count: int = 6) -> tuple[FloatArray, float]:
    """Ticks at a round step (1, 2, 2.5 or 5 times a power of ten) covering [low, high] with
    about ``count`` intervals; returns them and the step."""
    raw = (high - low) / count
    magnitude = 10.0 ** math.floor(math.log10(raw))
    step = next(m * magnitude for m in (1.0, 2.0, 2.5, 5.0, 10.0) if m * magnitude >= raw)
    first = math.ceil(low / step - 1e-9) * step
    ticks = np.arange(first, high + step * 1e-9, step)
    return ticks, step


def tick_label(value: float, step: float) -> str:
    """``value`` with as many decimals as ``step`` needs; never "-0"."""
    decimals = next(d for d in range(12) if abs(step * 10**d - round(step * 10**d)) < 1e-6)
    text = f"{value:.{decimals}f}"
    return text[1:] if text.startswith("-") and float(text) == 0.0 else text


def decade_label(exponent: int) -> str:
    """10^exponent as a plain number where short, else in e-notation."""
    if -4 <= exponent < 0:
        return f"{10.0**exponent:.{-exponent}f}"
    if 0 <= exponent <= 4:
        return str(10**exponent)
    return f"1e{exponent}"


def _num(value: float) -> str:
    return f"{value:.1f}"


def _text(
    x: float,
    y: float,
    text: str,
    size: float = 11,
    anchor: str = "middle",
    rotate: float | None = None,
    weight: str | None = None,
) -> str:
    transform = f' transform="rotate({rotate:g} {_num(x)} {_num(y)})"' if rotate else ""
    bold = f' font-weight="{weight}"' if weight else ""
    return (
        f'<text x="{_num(x)}" y="{_num(y)}" font-size="{size:g}" text-anchor="{anchor}"'
        f"{bold}{transform}>{escape(text)}</text>"
    )


def marker(x: float, y: float, style: Style) -> str:
    """One point drawn in ``style`` at pixel (x, y)."""
    r, c = style.size, style.color
    alpha = f' opacity="{style.opacity:g}"' if style.opacity < 1.0 else ""
    if style.marker == ".":
        return f'<circle cx="{_num(x)}" cy="{_num(y)}" r="{r:g}" fill="{c}"{alpha}/>'
    if style.marker == "o":
        return (
            f'<circle cx="{_num(x)}" cy="{_num(y)}" r="{r + 1.5:g}" fill="none" stroke="{c}"'
            f' stroke-width="1.3"{alpha}/>'
        )
    d = 2.0 * r + 1.0
    if style.marker == "+":
        path = f"M{_num(x - d)} {_num(y)}h{2 * d:g}M{_num(x)} {_num(y - d)}v{2 * d:g}"
    elif style.marker == "x":
        path = f"M{_num(x - d)} {_num(y - d)}l{2 * d:g} {2 * d:g}m0 {-2 * d:g}l{-2 * d:g} {2 * d:g}"
    elif style.marker == "_":
        path = f"M{_num(x - 2 * d)} {_num(y)}h{4 * d:g}"
    else:
        raise ValueError(f"unknown marker {style.marker!r}")
    return f'<path d="{path}" stroke="{c}" stroke-width="2" fill="none"{alpha}/>'


@dataclass(frozen=True)
class _Points:
    x: FloatArray
    y: FloatArray
    style: Style
    label: str | None


@dataclass(frozen=True)
class _Bars:
    x: FloatArray
    height: FloatArray
    color: str
    width: float
    label: str | None


@dataclass(frozen=True)
class _Arrow:
    start: tuple[float, float]
    end: tuple[float, float]
    color: str


@dataclass(frozen=True)
class _Circle:
    centre: tuple[float, float]
    radius: float
    color: str
    label: str | None


class Axes:
    """A plotting area at a pixel box of its figure. What is added is drawn when the figure is
    written, once every item's extent is known: the limits fit the data with a margin (a log
    axis to whole decades, an ``equal`` one with one scale on both axes)."""

    def __init__(self, left: float, top: float, width: float, height: float) -> None:
        self.left, self.top, self.width, self.height = left, top, width, height
        self.title = ""
        self.xlabel = ""
        self.ylabel = ""
        self.ylog = False
        self.equal = False
        self.categories: Sequence[str] | None = None  # x tick labels at 0, 1, 2, ...
        self.grid_x = True
        self.show_legend = True
        self._items: list[_Points | _Bars | _Arrow | _Circle] = []

    def points(self, x: ArrayLike, y: ArrayLike, style: Style, label: str | None = None) -> None:
        """A series of points (non-finite ones, and on a log axis those not above 0, left out:
        they have no place on it)."""
        xs = np.asarray(x, dtype=float).ravel()
        ys = np.asarray(y, dtype=float).ravel()
        keep = np.isfinite(xs) & np.isfinite(ys) & ((ys > 0) if self.ylog else True)
        self._items.append(_Points(xs[keep], ys[keep], style, label))

    def bars(
        self,
        x: ArrayLike,
        height: ArrayLike,
        color: str,
        width: float = 0.8,
        label: str | None = None,
    ) -> None:
        xs, hs = np.asarray(x, dtype=float), np.asarray(height, dtype=float)
        self._items.append(_Bars(xs, hs, color, width, label))

    def arrow(self, start: tuple[float, float], end: tuple[float, float], color: str) -> None:
        self._items.append(_Arrow(start, end, color))

    def circle(
        self, centre: tuple[float, float], radius: float, color: str, label: str | None = None
    ) -> None:
        """A circle of ``radius`` in data units: draw it on an ``equal`` axes to see a circle."""
        self._items.append(_Circle(centre, radius, color, label))

    # -- limits and scales --------------------------------------------------------------------

    def _extent(self) -> tuple[FloatArray, FloatArray]:
        xs: list[FloatArray] = []
        ys: list[FloatArray] = []
        for item in self._items:
            if isinstance(item, _Points):
                xs.append(item.x)
                ys.append(item.y)
            elif isinstance(item, _Bars):
                xs.append(np.concatenate([item.x - item.width / 2, item.x + item.width / 2]))
                ys.append(np.concatenate([item.height, [0.0]]))
            elif isinstance(item, _Arrow):
                xs.append(np.array([item.start[0], item.end[0]]))
                ys.append(np.array([item.start[1], item.end[1]]))
            else:
                (cx, cy), r = item.centre, item.radius
                xs.append(np.array([cx - r, cx + r]))
                ys.append(np.array([cy - r, cy + r]))
        empty = np.zeros(0)
        return np.concatenate(xs or [empty]), np.concatenate(ys or [empty])

    def _limits(self) -> tuple[tuple[float, float], tuple[float, float]]:
        xs, ys = self._extent()
        n = len(self.categories or ())
        xlim = (-0.6, n - 0.4) if self.categories is not None else _padded(xs)
        if self.ylog:
            positive = ys[np.isfinite(ys) & (ys > 0)]
            if positive.size == 0:
                ylim = (0.01, 1.0)
            else:
                low = math.floor(math.log10(positive.min()))
                high = math.ceil(math.log10(positive.max()))
                ylim = (10.0**low, 10.0 ** max(high, low + 1))
        else:
            ylim = _padded(ys, from_zero=any(isinstance(i, _Bars) for i in self._items))
        if self.equal:
            scale = max((xlim[1] - xlim[0]) / self.width, (ylim[1] - ylim[0]) / self.height)
            xlim = _widened(xlim, scale * self.width)
            ylim = _widened(ylim, scale * self.height)
        return xlim, ylim

    # -- drawing ------------------------------------------------------------------------------

    def render(self) -> list[str]:
        (x0, x1), (y0, y1) = self._limits()
        sx = self.width / (x1 - x0)

        def px(x: float) -> float:
            return self.left + (x - x0) * sx

        if self.ylog:
            ly0, ly1 = math.log10(y0), math.log10(y1)

            def py(y: float) -> float:
                return self.top + self.height - (math.log10(y) - ly0) / (ly1 - ly0) * self.height
        else:

            def py(y: float) -> float:
                return self.top + self.height - (y - y0) / (y1 - y0) * self.height

        out = [f'<g class="axes" data-title={quoteattr(self.title)}>']
        out += self._frame(px, py, (x0, x1), (y0, y1))
        for item in self._items:
            out += self._draw(item, px, py, sx)
        out.append(
            f'<rect x="{_num(self.left)}" y="{_num(self.top)}" width="{_num(self.width)}"'
            f' height="{_num(self.height)}" fill="none" stroke="#333" stroke-width="0.8"/>'
        )
        out += self._legend()
        out.append("</g>")
        return out

    def _frame(
        self,
        px: _Scale,
        py: _Scale,
        xlim: tuple[float, float],
        ylim: tuple[float, float],
    ) -> list[str]:
        """Grid, ticks, tick labels, axis labels and title."""
        out: list[str] = []
        bottom, right = self.top + self.height, self.left + self.width
        grid = 'stroke="#ccc" stroke-width="0.6"'
        if self.categories is not None:
            for i, name in enumerate(self.categories):
                x = px(i)
                out.append(_text(x + 4, bottom + 8, name, 10, "end", rotate=-60))
                out.append(f'<path d="M{_num(x)} {_num(bottom)}v4" stroke="#333"/>')
        else:
            ticks, step = nice_ticks(*xlim)
            for t in ticks:
                x = px(float(t))
                if self.grid_x:
                    out.append(f'<path d="M{_num(x)} {_num(self.top)}V{_num(bottom)}" {grid}/>')
                out.append(_text(x, bottom + 15, tick_label(float(t), step), 10))
        if self.ylog:
            lows, highs = round(math.log10(ylim[0])), round(math.log10(ylim[1]))
            yticks = [(10.0**k, decade_label(k)) for k in range(lows, highs + 1)]
        else:
            values, ystep = nice_ticks(*ylim)
            yticks = [(float(v), tick_label(float(v), ystep)) for v in values]
        for value, label in yticks:
            y = py(value)
            out.append(f'<path d="M{_num(self.left)} {_num(y)}H{_num(right)}" {grid}/>')
            out.append(_text(self.left - 5, y + 3.5, label, 10, "end"))
        if self.xlabel:
            out.append(_text(self.left + self.width / 2, bottom + 33, self.xlabel, 11))
        if self.ylabel:
            y_mid = self.top + self.height / 2
            out.append(_text(self.left - 48, y_mid, self.ylabel, 11, rotate=-90))
        for i, line in enumerate(reversed(self.title.splitlines())):
            out.append(_text(self.left + self.width / 2, self.top - 7 - 13 * i, line, 11))
        return out

    def _draw(
        self, item: _Points | _Bars | _Arrow | _Circle, px: _Scale, py: _Scale, sx: float
    ) -> list[str]:
        label = quoteattr(getattr(item, "label", None) or "")
        if isinstance(item, _Points):
            out = [f'<g class="series" data-label={label}>']
            if item.style.line and item.x.size > 1:
                path = " ".join(
                    f"{_num(px(x))},{_num(py(y))}" for x, y in zip(item.x, item.y, strict=True)
                )
                out.append(
                    f'<polyline points="{path}" fill="none" stroke="{item.style.color}"'
                    ' stroke-width="1.2"/>'
                )
            if item.style.marker is not None:
                out += [
                    marker(px(x), py(y), item.style) for x, y in zip(item.x, item.y, strict=True)
                ]
            return [*out, "</g>"]
        if isinstance(item, _Bars):
            out = [f'<g class="bars" data-label={label}>']
            for x, h in zip(item.x, item.height, strict=True):
                top, base = py(max(h, 0.0)), py(min(h, 0.0))
                out.append(
                    f'<rect x="{_num(px(x - item.width / 2))}" y="{_num(top)}"'
                    f' width="{_num(item.width * sx)}" height="{_num(base - top)}"'
                    f' fill="{item.color}"/>'
                )
            return [*out, "</g>"]
        if isinstance(item, _Arrow):
            (xa, ya), (xb, yb) = item.start, item.end
            return [_arrow(px(xa), py(ya), px(xb), py(yb), item.color)]
        (cx, cy), r = item.centre, item.radius
        return [
            f'<circle class="circle" data-label={label} cx="{_num(px(cx))}" cy="{_num(py(cy))}"'
            f' r="{r * sx:.2f}" fill="none" stroke="{item.color}" stroke-width="1.3"/>'
        ]

    def legend_entries(self) -> list[tuple[str, Style]]:
        """Each labelled item once, in the order added, as (label, how it is drawn)."""
        entries: dict[str, Style] = {}
        for item in self._items:
            label = getattr(item, "label", None)
            if not label or label in entries:
                continue
            if isinstance(item, _Points):
                entries[label] = item.style
            elif isinstance(item, _Bars):
                entries[label] = Style(item.color, marker="bar")
            elif isinstance(item, _Circle):
                entries[label] = Style(item.color, marker="ring")
        return list(entries.items())

    def _legend(self) -> list[str]:
        entries = self.legend_entries()
        if not entries or not self.show_legend:
            return []
        width = 34 + CHAR_WIDTH * 10 * max(len(label) for label, _ in entries)
        x, y = self.left + self.width - width - 8, self.top + 8
        return legend(entries, x, y, vertical=True)


def _padded(values: FloatArray, from_zero: bool = False) -> tuple[float, float]:
    finite = values[np.isfinite(values)]
    if finite.size == 0:
        return (0.0, 1.0)
    low, high = float(finite.min()), float(finite.max())
    if from_zero:
        low, high = min(low, 0.0), max(high, 0.0)
    span = high - low or max(abs(high), 1.0)
    margin = 0.05 * span
    return (low if from_zero and low == 0.0 else low - margin, high + margin)


def _widened(limits: tuple[float, float], span: float) -> tuple[float, float]:
    centre = (limits[0] + limits[1]) / 2
    return (centre - span / 2, centre + span / 2)


def _arrow(xa: float, ya: float, xb: float, yb: float, color: str) -> str:
    """A line from a to b with an open head at b (in pixels)."""
    length = math.hypot(xb - xa, yb - ya)
    head = ""
    if length > 0:
        ux, uy = (xb - xa) / length, (yb - ya) / length
        size = min(7.0, 0.5 * length)
        left = (xb - size * (ux - 0.5 * uy), yb - size * (uy + 0.5 * ux))
        right = (xb - size * (ux + 0.5 * uy), yb - size * (uy - 0.5 * ux))
        head = (
            f"M{_num(left[0])} {_num(left[1])}L{_num(xb)} {_num(yb)}"
            f"L{_num(right[0])} {_num(right[1])}"
        )
    return (
        f'<path class="arrow" d="M{_num(xa)} {_num(ya)}L{_num(xb)} {_num(yb)}{head}"'
        f' stroke="{color}" stroke-width="1.4" fill="none"/>'
    )


def legend(
    entries: Sequence[tuple[str, Style]], x: float, y: float, vertical: bool = True
) -> list[str]:
    """A boxed legend with its top left corner at (x, y)."""
    out = ['<g class="legend">']
    row, size = 16, 10
    widths = [(30 if vertical else 42) + CHAR_WIDTH * size * len(label) for label, _ in entries]
    box_w = max(widths) + 4 if vertical else sum(widths) + 4
    box_h = row * len(entries) + 6 if vertical else row + 6
    out.append(
        f'<rect x="{_num(x)}" y="{_num(y)}" width="{_num(box_w)}" height="{_num(box_h)}"'
        ' fill="white" fill-opacity="0.85" stroke="#bbb" stroke-width="0.6"/>'
    )
    cx, cy = x + 14, y + 3 + row / 2
    for (label, style), width in zip(entries, widths, strict=True):
        if style.marker == "bar":
            out.append(
                f'<rect x="{_num(cx - 7)}" y="{_num(cy - 5)}" width="14" height="10"'
                f' fill="{style.color}"/>'
            )
        elif style.marker == "ring":
            out.append(
                f'<circle cx="{_num(cx)}" cy="{_num(cy)}" r="5" fill="none"'
                f' stroke="{style.color}" stroke-width="1.3"/>'
            )
        else:
            if style.line or style.marker is None:
                out.append(
                    f'<path d="M{_num(cx - 9)} {_num(cy)}h18" stroke="{style.color}"'
                    ' stroke-width="1.4"/>'
                )
            if style.marker is not None:
                out.append(marker(cx, cy, Style(style.color, style.marker, size=2.5)))
        out.append(_text(cx + 14, cy + 3.5, label, size, "start"))
        if vertical:
            cy += row
        else:
            cx += width
    out.append("</g>")
    return out


class Figure:
    """A figure of ``width`` x ``height`` pixels holding axes, text and legends."""

    def __init__(self, width: float, height: float, title: str = "") -> None:
        self.width, self.height, self.title = width, height, title
        self.axes: list[Axes] = []
        self._extra: list[str] = []

    def add_axes(self, left: float, top: float, width: float, height: float) -> Axes:
        axes = Axes(left, top, width, height)
        self.axes.append(axes)
        return axes

    def legend(self, entries: Sequence[tuple[str, Style]], x: float, y: float) -> None:
        """A legend for the whole figure, in a row from (x, y)."""
        self._extra += legend(entries, x, y, vertical=False)

    def svg(self) -> str:
        body = [
            f'<svg xmlns="http://www.w3.org/2000/svg" width="{self.width:g}"'
            f' height="{self.height:g}" viewBox="0 0 {self.width:g} {self.height:g}"'
            f' font-family="{FONT}">',
            f'<rect width="{self.width:g}" height="{self.height:g}" fill="white"/>',
        ]
        if self.title:
            body.append(_text(self.width / 2, 20, self.title, 13, weight="bold"))
        for axes in self.axes:
            body += axes.render()
        body += self._extra
        body.append("</svg>")
        return "\n".join(body) + "\n"

    def save(self, path: Path) -> None:
        path.write_text(self.svg(), encoding="utf-8")
