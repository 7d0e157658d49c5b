"""The statechart figure, measured as drawn: every state and transition shown, nothing overlaps.

The figure is drawn on the Agg canvas and the window extent (in pixels) of every Text artist
and every state box is read back. State names are the texts equal to a state's name;
transition labels are the texts made of TaskChart event names; any other text (the title)
must keep clear of the labels too. A state's box is the smallest box holding its name.

Tolerance: two extents "overlap" when they share more than OVERLAP_TOLERANCE_PX = 0 px of
width and of height, so touching edges pass and a shared strip of any width fails; "inside"
allows the same 0 px. Nothing here depends on the layout, so the test judges any drawing.
"""

from __future__ import annotations

import itertools
import re
from collections import Counter
from dataclasses import dataclass

import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.patches import FancyArrowPatch, FancyBboxPatch
from matplotlib.transforms import Bbox, BboxBase

from pickplace.task.statechart import TaskChart
from pickplace.view.statechart_figure import statechart_figure

OVERLAP_TOLERANCE_PX = 0.0  # [px] extents may touch but share no area
EVENT = re.compile(r"[A-Za-z_]+")  # an event name, as a label spells it


def overlap(a: BboxBase, b: BboxBase) -> bool:
    """Whether `a` and `b` share more than the tolerance in both directions."""
    dx = min(a.x1, b.x1) - max(a.x0, b.x0)
    dy = min(a.y1, b.y1) - max(a.y0, b.y0)
    return dx > OVERLAP_TOLERANCE_PX and dy > OVERLAP_TOLERANCE_PX


def inside(inner: BboxBase, outer: BboxBase) -> bool:
    """Whether `inner` lies in `outer`, up to the tolerance."""
    tol = OVERLAP_TOLERANCE_PX
    return (
        inner.x0 >= outer.x0 - tol
        and inner.y0 >= outer.y0 - tol
        and inner.x1 <= outer.x1 + tol
        and inner.y1 <= outer.y1 + tol
    )


def chart_labels() -> Counter[frozenset[str]]:
    """The event sets one label each should show: TaskChart's events per (source, target)."""
    pairs: dict[tuple[str, str], set[str]] = {}
    for state in TaskChart.states_map.values():
        for transition in state.transitions:
            # "done.state.x" is python-statemachine's alias of the event "done_state_x"
            names = {str(e) for e in transition.events if "." not in str(e)}
            if names:
                pairs.setdefault((transition.source.id, transition.target.id), set()).update(names)
    return Counter(frozenset(names) for names in pairs.values())


@dataclass
class Drawn:
    """Extents [px] of what the figure shows after a real Agg draw."""

    frame: BboxBase
    boxes: list[Bbox]  # one per state box
    arrows: list[Bbox]
    names: dict[str, list[Bbox]]  # state id -> extents of the texts showing its name
    labels: list[tuple[str, Bbox]]  # transition label text, extent
    others: list[tuple[str, Bbox]]  # any other text, e.g. the title

    def box_of(self, state_id: str) -> Bbox:
        """The smallest box holding the state's name."""
        (name,) = self.names[state_id]
        holding = [b for b in self.boxes if inside(name, b)]
        assert holding, f"the name of {state_id} lies in no box"
        return min(holding, key=lambda b: b.width * b.height)

    def is_compound_box(self, box: Bbox) -> bool:
        return any(b is not box and inside(b, box) for b in self.boxes)


@pytest.fixture(scope="module")
def drawn() -> Drawn:
    fig = statechart_figure()
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    renderer = canvas.get_renderer()
    patches = [p for ax in fig.axes for p in ax.patches]
    texts = fig.texts + [t for ax in fig.axes for t in ax.texts]
    state_of = {s.name: s.id for s in TaskChart.states_map.values()}
    events = {e for names in chart_labels() for e in names}
    names: dict[str, list[Bbox]] = {s: [] for s in TaskChart.states_map}
    labels, others = [], []
    for text in texts:
        s, extent = text.get_text(), text.get_window_extent(renderer)
        if s in state_of:
            names[state_of[s]].append(extent)
        elif set(EVENT.findall(s)) <= events and EVENT.findall(s):
            labels.append((s, extent))
        else:
            others.append((s, extent))
    return Drawn(
        frame=fig.bbox,
        boxes=[p.get_window_extent(renderer) for p in patches if isinstance(p, FancyBboxPatch)],
        arrows=[p.get_window_extent(renderer) for p in patches if isinstance(p, FancyArrowPatch)],
        names=names,
        labels=labels,
        others=others,
    )


def test_each_state_name_is_drawn_once_inside_its_own_box(drawn: Drawn) -> None:
    assert len(drawn.boxes) == len(TaskChart.states_map)
    for state_id, extents in drawn.names.items():
        assert len(extents) == 1, state_id
    own = [drawn.box_of(s) for s in TaskChart.states_map]
    assert len({id(b) for b in own}) == len(own)  # no two states share a box
    for state in TaskChart.states_map.values():
        for parent in state.ancestors():
            assert inside(drawn.box_of(state.id), drawn.box_of(parent.id)), state.id


def test_state_names_keep_clear_of_each_other_and_of_other_boxes(drawn: Drawn) -> None:
    bad: list[tuple[str, object]] = [
        (a, b)
        for (a, [ea]), (b, [eb]) in itertools.combinations(drawn.names.items(), 2)
        if overlap(ea, eb)
    ]
    for state_id, [extent] in drawn.names.items():
        own = drawn.box_of(state_id)
        # a name may lie in its own box and in the compounds around it, in no other
        bad += [
            (state_id, b)
            for b in drawn.boxes
            if b is not own and not inside(own, b) and overlap(extent, b)
        ]
    assert bad == []


def test_each_transition_has_exactly_one_label(drawn: Drawn) -> None:
    shown = Counter(frozenset(EVENT.findall(s)) for s, _ in drawn.labels)
    assert shown == chart_labels()
    assert len(drawn.arrows) == sum(chart_labels().values())


def test_no_label_overlaps_another_label_a_state_name_or_other_text(drawn: Drawn) -> None:
    bad = [
        (a, b) for (a, ea), (b, eb) in itertools.combinations(drawn.labels, 2) if overlap(ea, eb)
    ]
    names = [(s, e) for s, [e] in drawn.names.items()]
    for label, extent in drawn.labels:
        bad += [(label, other) for other, e in names + drawn.others if overlap(extent, e)]
    assert bad == []


def test_no_label_overlaps_a_state_box(drawn: Drawn) -> None:
    bad = []
    for label, extent in drawn.labels:
        for box in drawn.boxes:
            # a compound's free inside is open ground: a label may lie wholly in it, but
            # may not cross its border
            if overlap(extent, box) and not (drawn.is_compound_box(box) and inside(extent, box)):
                bad.append((label, box))
    assert bad == []


def test_everything_lies_inside_the_figure(drawn: Drawn) -> None:
    extents = [e for [e] in drawn.names.values()] + [e for _, e in drawn.labels + drawn.others]
    assert [e for e in extents + drawn.boxes + drawn.arrows if not inside(e, drawn.frame)] == []
