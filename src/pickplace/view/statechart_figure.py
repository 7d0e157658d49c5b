"""The task's statechart drawn from `TaskChart`'s definition with matplotlib (no Graphviz)."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from pickplace.task.statechart import TaskChart, transitions

if TYPE_CHECKING:
    from matplotlib.figure import Figure
    from matplotlib.text import Text

# Where each state is drawn, as fractions of the figure: (x, y, width, height). SELECT, the
# compound and REST share a band so that SELECT -> REST can pass below the compound and
# SETDOWN; the compound's children stand in a row, in the order they are visited.
_LAYOUT = {
    "select": (0.03, 0.42, 0.13, 0.12),
    "pickandplace": (0.26, 0.50, 0.49, 0.34),
    "pick": (0.285, 0.60, 0.10, 0.12),
    "place": (0.455, 0.60, 0.10, 0.12),
    "placed": (0.625, 0.60, 0.10, 0.12),
    "setdown": (0.43, 0.20, 0.14, 0.12),
    "rest": (0.84, 0.42, 0.13, 0.12),
    "finished": (0.84, 0.10, 0.13, 0.12),
}
_FIGURE_PX = (1000, 600)  # [px] width, height (the demo's statechart.png)
_GAP_PX = 4.0  # [px] clear space kept around each transition label and between edge and box
_BENDS = (0.0, 0.15, -0.15, 0.3, -0.3, 0.45, -0.45, 0.6, -0.6)  # curvatures tried, straight first
_ALONG = (0.5, 0.4, 0.6, 0.3, 0.7, 0.2, 0.8)  # where on its edge a label may sit (0 = source)
_SAMPLES = 400  # points per edge: under 3 px apart, so the 4 px gap checks miss no line

_Point = tuple[float, float]
_Rect = tuple[float, float, float, float]  # x0, y0, x1, y1 [px]


def _box(state_id: str) -> _Rect:
    # the layout fractions scaled to pixels; the axes use pixels as data units
    fx, fy, fw, fh = _LAYOUT[state_id]
    width, height = _FIGURE_PX
    return (fx * width, fy * height, (fx + fw) * width, (fy + fh) * height)


def _widened(r: _Rect, margin: float) -> _Rect:
    return (r[0] - margin, r[1] - margin, r[2] + margin, r[3] + margin)


def _overlaps(a: _Rect, b: _Rect) -> bool:
    return a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]


def _contains(outer: _Rect, inner: _Rect) -> bool:
    return (
        outer[0] <= inner[0]
        and outer[1] <= inner[1]
        and inner[2] <= outer[2]
        and inner[3] <= outer[3]
    )


def _inside(points: np.ndarray, r: _Rect) -> np.ndarray:
    """Which of `points` (n x 2) lie in `r`."""
    x, y = points[:, 0], points[:, 1]
    return np.asarray((r[0] <= x) & (x <= r[2]) & (r[1] <= y) & (y <= r[3]))


def _bezier(p0: _Point, c: _Point, p1: _Point, t: np.ndarray) -> np.ndarray:
    """Points of the quadratic Bézier p0, c, p1 at parameters `t` (n x 2)."""
    u = (1 - t)[:, None]
    s = t[:, None]
    return np.asarray(u * u * np.array(p0) + 2 * u * s * np.array(c) + s * s * np.array(p1))


def _crossings(a: np.ndarray, b: np.ndarray) -> int:
    """How many segments of polyline `a` cross segments of polyline `b`."""

    def cross(v: np.ndarray, w: np.ndarray) -> np.ndarray:
        return np.asarray(v[..., 0] * w[..., 1] - v[..., 1] * w[..., 0])

    p, r = a[:-1, None, :], (a[1:] - a[:-1])[:, None, :]
    q, s = b[None, :-1, :], (b[1:] - b[:-1])[None, :, :]
    denom = cross(r, s)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = cross(q - p, s) / denom
        u = cross(q - p, r) / denom
    return int(np.sum((denom != 0) & (t >= 0) & (t <= 1) & (u >= 0) & (u <= 1)))


def _route(
    source: str, target: str, bends: list[float], drawn: list[np.ndarray]
) -> tuple[_Point, _Point, _Point]:
    """The drawn piece (start, control, end) of a curved edge between two state boxes.

    The curve runs centre to centre and is cut where it leaves the source's box and enters
    the target's. Of the curvatures in `bends`, the first wins that keeps the piece out of
    every other box (enclosing compounds aside), inside the figure and off the edges `drawn`
    so far; failing that, the one with fewest points in boxes, then fewest crossings.
    """
    a, b = _widened(_box(source), _GAP_PX), _widened(_box(target), _GAP_PX)
    p0 = ((a[0] + a[2]) / 2, (a[1] + a[3]) / 2)
    p1 = ((b[0] + b[2]) / 2, (b[1] + b[3]) / 2)
    dx, dy = p1[0] - p0[0], p1[1] - p0[1]
    enclosing = {s.id for s in TaskChart.states_map[source].ancestors()}
    enclosing |= {s.id for s in TaskChart.states_map[target].ancestors()}
    obstacles = [
        _widened(_box(k), _GAP_PX) for k in _LAYOUT if k not in enclosing | {source, target}
    ]
    frame = (_GAP_PX, _GAP_PX, _FIGURE_PX[0] - _GAP_PX, _FIGURE_PX[1] - _GAP_PX)
    t = np.linspace(0.0, 1.0, _SAMPLES)
    best: tuple[tuple[int, int], tuple[_Point, _Point, _Point]] | None = None
    for bend in bends:
        # arc3's control point: the chord's midpoint moved sideways by bend x chord length
        c = (p0[0] + dx / 2 + bend * dy, p0[1] + dy / 2 - bend * dx)
        points = _bezier(p0, c, p1, t)
        t0 = t[np.argmax(~_inside(points, a))]
        t1 = t[len(t) - 1 - np.argmax(~_inside(points[::-1], b))]
        piece = points[(t >= t0) & (t <= t1)]
        hits = sum(int(_inside(piece, r).sum()) for r in obstacles)
        hits += int((~_inside(piece, frame)).sum())
        crossings = sum(_crossings(piece[::10], other[::10]) for other in drawn)  # coarse is enough
        # the piece between t0 and t1 is a quadratic Bézier too (de Casteljau)
        start = tuple(_bezier(p0, c, p1, np.array([t0]))[0])
        end = tuple(_bezier(p0, c, p1, np.array([t1]))[0])
        control = (
            (1 - t0) * (1 - t1) * np.array(p0)
            + ((1 - t0) * t1 + t0 * (1 - t1)) * np.array(c)
            + t0 * t1 * np.array(p1)
        )
        candidate = ((hits, crossings), (start, tuple(control), end))
        if best is None or candidate[0] < best[0]:
            best = candidate
        if hits == 0 and crossings == 0:
            break
    assert best is not None
    return best[1]


def _label_spot(
    piece: np.ndarray,
    size: _Point,
    region: set[str],
    taken: list[_Rect],
    others: list[np.ndarray],
) -> _Point:
    """Where to centre a transition label of `size` (w, h) px next to its edge `piece`.

    Tried along the edge (middle first), beside it on either side, then across it. A spot
    must stay `_GAP_PX` clear of the `taken` texts and of every box but the compounds in
    `region` (those enclosing the edge), which must hold it; it should also stay clear of
    the `others` edges, a wish dropped if no spot grants it.
    """
    w, h = size
    frame = (0.0, 0.0, float(_FIGURE_PX[0]), float(_FIGURE_PX[1]))
    boxes = {k: _box(k) for k in _LAYOUT}
    candidates = []
    for along in _ALONG:
        i = round(along * (len(piece) - 1))
        x, y = piece[i]
        tx, ty = piece[min(i + 1, len(piece) - 1)] - piece[max(i - 1, 0)]
        nx, ny = -ty / math.hypot(tx, ty), tx / math.hypot(tx, ty)
        # far enough along the normal that the label's box clears the edge at this point
        off = abs(nx) * w / 2 + abs(ny) * h / 2 + _GAP_PX
        candidates += [(x + nx * off, y + ny * off), (x - nx * off, y - ny * off), (x, y)]

    def fits(cx: float, cy: float, avoid_edges: bool) -> bool:
        rect = (cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2)
        clear = _widened(rect, _GAP_PX)
        if not _contains(frame, clear) or any(_overlaps(clear, r) for r in taken):
            return False
        for k, box in boxes.items():
            if (k in region and not _contains(box, clear)) or (
                k not in region and _overlaps(clear, box)
            ):
                return False
        return not (avoid_edges and any(_inside(e, clear).any() for e in others))

    for avoid_edges in (True, False):
        for cx, cy in candidates:
            if fits(cx, cy, avoid_edges):
                return (cx, cy)
    return candidates[2]  # the edge's middle; the figure test will report the overlap


def statechart_figure() -> Figure:
    """The statechart drawn from TaskChart's definition (states, nesting, transitions).

    The boxes come from `_LAYOUT`; each transition's curve and label are placed here so that
    no label touches another label, a box or a state name (tests/test_statechart_figure.py
    measures this on the drawn figure).
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import FancyArrowPatch, FancyBboxPatch
    from matplotlib.path import Path

    width, height = _FIGURE_PX
    fig = Figure(figsize=(width / 100, height / 100), dpi=100)
    renderer = FigureCanvasAgg(fig).get_renderer()  # to measure texts before placing labels
    ax = fig.add_axes((0.0, 0.0, 1.0, 1.0))
    ax.set_xlim(0, width)  # data units are pixels, so measured extents need no conversion
    ax.set_ylim(0, height)
    ax.axis("off")

    def extent(text: Text) -> _Rect:
        e = text.get_window_extent(renderer)
        return (e.x0, e.y0, e.x1, e.y1)

    title = ax.text(
        10, height - 10, "pickplace task statechart (drawn from TaskChart)", fontsize=11, va="top"
    )
    taken = [extent(title)]  # texts that transition labels must keep clear of
    for state in TaskChart.states_map.values():
        x0, y0, x1, y1 = _box(state.id)
        compound = bool(state.states)
        ax.add_patch(
            FancyBboxPatch(
                (x0, y0),
                x1 - x0,
                y1 - y0,
                boxstyle="round,pad=0,rounding_size=10",
                facecolor="none" if compound else ("0.92" if not state.final else "0.8"),
                edgecolor="0.2",
                linewidth=1.4 if compound else 1.0,
                linestyle="--" if compound else "-",
            )
        )
        name = ax.text(
            (x0 + x1) / 2,
            y1 - 18 if compound else (y0 + y1) / 2,  # a compound's name heads its box
            state.name,
            ha="center",
            va="center",
            fontsize=10,
            fontweight="bold" if compound else "normal",
        )
        taken.append(extent(name))

    rows = transitions()
    pairs = {(s, t) for s, t, _ in rows}
    pieces: list[np.ndarray] = []
    for source, target, _ in rows:
        # a pair joined both ways takes two bends of one sign: opposite sides of the chord
        bends = [b for b in _BENDS if b > 0] if (target, source) in pairs else list(_BENDS)
        start, control, end = _route(source, target, bends, pieces)
        path = Path([start, control, end], [Path.MOVETO, Path.CURVE3, Path.CURVE3])
        ax.add_patch(
            FancyArrowPatch(
                path=path,
                arrowstyle="-|>",
                mutation_scale=12,
                color="tab:blue",
                linewidth=1.0,
            )
        )
        pieces.append(_bezier(start, control, end, np.linspace(0.0, 1.0, _SAMPLES)))

    for (source, target, events), piece in zip(rows, pieces, strict=True):
        label = ax.text(
            0,
            0,
            events.replace(", ", ",\n"),  # one event a line keeps labels narrow
            fontsize=8,
            color="tab:blue",
            ha="center",
            va="center",
            linespacing=1.1,
            bbox={
                "facecolor": "white",
                "edgecolor": "none",
                "pad": 1.0,
            },  # if it must sit on a line
        )
        e = extent(label)
        region = {s.id for s in TaskChart.states_map[source].ancestors()}
        region &= {s.id for s in TaskChart.states_map[target].ancestors()}
        others = [p for p in pieces if p is not piece]
        label.set_position(_label_spot(piece, (e[2] - e[0], e[3] - e[1]), region, taken, others))
        taken.append(extent(label))
    return fig
