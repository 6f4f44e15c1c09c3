"""Drawing primitives for the book's diagrams (used by ``pipeline/diagrams.py``).

Two kinds of drawing:

- mechanical schematics in plain matplotlib: masses as boxes, springs as
  zigzags, dampers as dashpots, the fixed world as a hatched wall;
- block diagrams with `schemdraw <https://schemdraw.readthedocs.io>`_ on a
  matplotlib axis: blocks, summing junctions and wires placed at absolute
  coordinates, so that every diagram's layout is written out in its function.

Every primitive draws onto an axis that :func:`canvas` made; the figure is then
saved by the stage with ``ctx.savefig``.
"""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
import schemdraw
import schemdraw.dsp as dsp
import schemdraw.flow as flow
from matplotlib.patches import Polygon, Rectangle

LW = 1.3
#: The smallest text in a diagram [pt] as drawn; the book shows each diagram at a width
#: that keeps it at 8 pt or more on the page (test_figure_text_is_legible_at_page_width).
FONT = 10


def canvas(width: float, height: float, xlim, ylim):
    """A figure of `width` x `height` inches with an equal-aspect, axis-free axis.

    Parameters
    ----------
    width, height : float
        Figure size in inches.
    xlim, ylim : tuple of float
        The drawing's extent in drawing units.

    Returns
    -------
    fig, ax : matplotlib Figure and Axes
    """
    fig, ax = plt.subplots(figsize=(width, height))
    fig.subplots_adjust(0.01, 0.01, 0.99, 0.99)
    ax.set_xlim(*xlim)
    ax.set_ylim(*ylim)
    ax.set_aspect("equal")
    ax.axis("off")
    return fig, ax


# --- mechanical schematics ------------------------------------------------


def ground(ax, x: float, y0: float, y1: float, side: str = "left", depth: float = 0.3) -> None:
    """A wall at `x` from `y0` to `y1`, hatched on `side` (the fixed world)."""
    sign = -1 if side == "left" else 1
    ax.plot([x, x], [y0, y1], color="k", lw=LW * 1.5)
    ax.add_patch(Rectangle((min(x, x + sign * depth), y0), depth, y1 - y0, hatch="///",
                           fill=False, lw=0, edgecolor="0.35"))


def floor(ax, x0: float, x1: float, y: float, depth: float = 0.3) -> None:
    """A floor from `x0` to `x1` at height `y`, hatched below."""
    ax.plot([x0, x1], [y, y], color="k", lw=LW * 1.5)
    ax.add_patch(Rectangle((x0, y - depth), x1 - x0, depth, hatch="///", fill=False, lw=0,
                           edgecolor="0.35"))


def mass(ax, x: float, y: float, w: float, h: float, label: str) -> None:
    """A mass (or inertia) as a box with lower-left corner (`x`, `y`)."""
    ax.add_patch(Rectangle((x, y), w, h, facecolor="0.92", edgecolor="k", lw=LW))
    ax.text(x + w / 2, y + h / 2, label, ha="center", va="center", fontsize=FONT + 2)


def spring(ax, x0: float, x1: float, y: float, label: str, n: int = 6, amp: float = 0.15,
           above: bool = True) -> None:
    """A horizontal zigzag spring from `x0` to `x1` at height `y`, labelled."""
    lead = 0.2 * (x1 - x0)
    xs = np.linspace(x0 + lead, x1 - lead, 2 * n + 1)
    ys = y + amp * np.array([0] + [(-1) ** i for i in range(2 * n - 1)] + [0])
    ax.plot([x0, *xs, x1], [y, *ys, y], color="k", lw=LW)
    ax.text((x0 + x1) / 2, y + (amp + 0.12 if above else -amp - 0.12), label, ha="center",
            va="bottom" if above else "top", fontsize=FONT)


def dashpot(ax, x0: float, x1: float, y: float, label: str, h: float = 0.3,
            above: bool = False) -> None:
    """A horizontal dashpot (damper) from `x0` to `x1` at height `y`, labelled."""
    xm = (x0 + x1) / 2
    cw = 0.35 * (x1 - x0)  # cylinder length
    c0 = xm - cw / 2
    ax.plot([x0, c0 + 0.5 * cw], [y, y], color="k", lw=LW)  # rod to the piston
    ax.plot([c0 + 0.5 * cw] * 2, [y - 0.7 * h / 2, y + 0.7 * h / 2], color="k", lw=LW * 1.5)
    ax.plot([c0 + cw, c0, c0, c0 + cw], [y + h / 2, y + h / 2, y - h / 2, y - h / 2],
            color="k", lw=LW)  # the cylinder, open toward the piston's side
    ax.plot([c0 + cw, c0 + cw], [y - h / 2, y + h / 2], color="k", lw=LW)
    ax.plot([c0 + cw, x1], [y, y], color="k", lw=LW)
    ax.plot([c0, c0], [y - h / 2, y + h / 2], color="k", lw=LW)
    ax.text(xm, y + (h / 2 + 0.1 if above else -h / 2 - 0.1), label, ha="center",
            va="bottom" if above else "top", fontsize=FONT)


def spring_damper(ax, x0: float, x1: float, yc: float, k: str, d: str, gap: float = 0.45) -> None:
    """A spring (above) and a dashpot (below) in parallel between `x0` and `x1`."""
    ax.plot([x0, x0], [yc - gap, yc + gap], color="k", lw=LW)
    ax.plot([x1, x1], [yc - gap, yc + gap], color="k", lw=LW)
    spring(ax, x0, x1, yc + gap, k)
    dashpot(ax, x0, x1, yc - gap, d)


def coordinate(ax, x: float, y: float, label: str, length: float = 0.6) -> None:
    """A displacement (angle) coordinate: a tick at `x` and an arrow to the right."""
    ax.plot([x, x], [y - 0.12, y + 0.12], color="k", lw=LW)
    ax.annotate("", xy=(x + length, y), xytext=(x, y),
                arrowprops=dict(arrowstyle="-|>", lw=LW, color="k", shrinkA=0, shrinkB=0))
    ax.text(x + length + 0.08, y, label, ha="left", va="center", fontsize=FONT + 1)


def load(ax, x: float, y: float, label: str, length: float = 0.7, color: str = "C3") -> None:
    """An applied force (torque) arrow ending at (`x`, `y`), pointing right."""
    ax.annotate("", xy=(x, y), xytext=(x - length, y),
                arrowprops=dict(arrowstyle="-|>", lw=LW * 1.3, color=color, shrinkA=0, shrinkB=0))
    ax.text(x - length - 0.08, y, label, ha="right", va="center", fontsize=FONT + 1, color=color)


def bracket(ax, x0: float, x1: float, y: float, label: str) -> None:
    """A dashed frame label under a span (a group of elements)."""
    ax.plot([x0, x0, x1, x1], [y + 0.12, y, y, y + 0.12], color="0.4", lw=0.9, ls="--")
    ax.text((x0 + x1) / 2, y - 0.08, label, ha="center", va="top", fontsize=FONT,
            color="0.3")


# --- block diagrams (schemdraw) -------------------------------------------


class Blocks:
    """A schemdraw drawing on a matplotlib axis, with absolutely placed parts.

    Parameters
    ----------
    ax : matplotlib Axes
        From :func:`canvas`.
    """

    def __init__(self, ax):
        self.ax = ax
        self.d = schemdraw.Drawing(canvas=ax, show=False)
        self.d.config(fontsize=FONT, lw=LW)

    def block(self, xy, text: str, w: float = 1.6, h: float = 0.9, fill: str = "white"):
        """A block centred at `xy`; returns the element (anchors N, S, E, W)."""
        return self.d.add(dsp.Box(w=w, h=h).theta(0).at(xy).anchor("center").label(text, loc="center")
                          .fill(fill))

    def sum(self, xy, signs: dict[str, str] | None = None):
        """A summing junction centred at `xy`; `signs` maps 'W','N','S','E' to '+'/'-'."""
        s = self.d.add(dsp.Sum().theta(0).at(xy).anchor("center"))
        offsets = {"W": (-0.32, 0.22), "N": (0.2, 0.32), "S": (0.2, -0.34), "E": (0.32, 0.22)}
        for side, sign in (signs or {}).items():
            dx, dy = offsets[side]
            self.ax.text(xy[0] + dx, xy[1] + dy, sign, ha="center", va="center",
                         fontsize=FONT + 1)
        return s

    def wire(self, start, end, label: str = "", shape: str = "-", arrow: bool = True,
             loc: str = "top", k: float = 1.0):
        """A wire from `start` to `end` (shape as in :class:`schemdraw.dsp.Wire`)."""
        w = dsp.Wire(shape, k=k, arrow="->" if arrow else None).at(start).to(end)
        if label:
            w.label(label, loc=loc)
        return self.d.add(w)

    def text(self, xy, s: str, ha: str = "center", va: str = "center", **kw) -> None:
        """Free text at `xy` (signal names at the ends of wires)."""
        self.ax.text(*xy, s, ha=ha, va=va, fontsize=kw.pop("fontsize", FONT + 1), **kw)

    def dot(self, xy):
        """A branch point."""
        return self.d.add(dsp.Dot().theta(0).at(xy))

    def frame(self, x0: float, y0: float, x1: float, y1: float, label: str,
              where: str = "top") -> None:
        """A dashed frame around a group of blocks, labelled inside at its top or bottom left."""
        self.ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, ls="--", lw=0.9,
                                    edgecolor="0.45"))
        y, va = (y1 - 0.08, "top") if where == "top" else (y0 + 0.08, "bottom")
        self.ax.text(x0 + 0.08, y, label, ha="left", va=va, fontsize=FONT, color="0.3")

    def step(self, xy, text: str, w: float = 3.6, h: float = 0.8, kind: str = "box"):
        """A flowchart step centred at `xy` (kind 'box', 'start' or 'decision')."""
        if kind == "start":
            e = flow.Start(w=w, h=h)
        elif kind == "decision":
            e = flow.Decision(w=w, h=h)
        else:
            e = flow.Box(w=w, h=h)
        return self.d.add(e.theta(0).at(xy).anchor("center").label(text, loc="center"))

    def draw(self) -> None:
        """Render the drawing onto the axis (keeping the axis's limits)."""
        xlim, ylim = self.ax.get_xlim(), self.ax.get_ylim()
        self.d.draw(show=False)
        self.ax.set_xlim(*xlim)
        self.ax.set_ylim(*ylim)
        self.ax.axis("off")


def polygon(ax, points, **kw) -> None:
    """A closed polygon (used for a motor's symbol)."""
    ax.add_patch(Polygon(points, closed=True, **kw))
